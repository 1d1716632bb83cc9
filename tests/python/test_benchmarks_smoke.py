"""Every benchmark in bench/ runs at its smoke size (``--smoke``, a few seconds each), so that
none can rot unnoticed: each exits 0, prints its ratio or summary line, and writes its JSON with
the figures' context (versions, threads) where it has one.

The figures themselves come from the full sizes (`make figures`, bench/results/*.json).
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HAVE = {name: importlib.util.find_spec(name) is not None for name in ("bpy", "spams", "matplotlib", "distributed")}

# (script, what it needs, a line its output must hold, keys its JSON must hold)
BENCHMARKS = [
    ("bench_nnls.py", (), "ratio vitrail", ("ratio", "ratio_solve_only", "context")),
    ("bench_sparse.py", ("spams",), "ratio vitrail", ("ratio", "ratio_solves", "context")),
    ("bench_l1ball.py", ("spams",), "SPAMS/ours", ("rows", "context")),
    ("bench_learning.py", ("spams",), "ratio ours/spams", ("t_ours", "t_spams", "context")),
    ("bench_relight.py", (), "x scipy.sparse", ("rows", "context")),
    ("bench_relight_sizes.py", (), "slowest against scipy.sparse", ("rows", "context")),
    ("bench_speed_accuracy.py", ("spams", "matplotlib"), "eq. (12) coupled / eq. (10) per channel",
     ("recovery", "relight", "context")),
    ("bench_code_size.py", (), "recover_sparse default (compact)", ("default", "rows")),
    ("bench_recovery_choices.py", (), "range over the", ("shift_modes", "shift_under_skies", "sky_condition_numbers", "context")),
    ("bench_ensemble.py", (), "ensemble against one recovery", ("rows", "context")),
    ("bench_tiled_memory.py", (), "tiled / in-memory", ("runs", "bound")),
    ("bench_scale.py", ("distributed",), "whole Rose window", ("runs", "rose_hours_this_box", "context")),
    ("bench_lod_node.py", ("bpy",), "pyramid", ("results",)),
    ("bench_node.py", ("bpy",), "node update", ("node_update_ms",)),
]


@pytest.mark.parametrize("script, needs, line, keys", BENCHMARKS, ids=[b[0] for b in BENCHMARKS])
def test_benchmark_smoke(tmp_path, script, needs, line, keys):
    missing = [n for n in needs if not HAVE[n]]
    if missing:
        pytest.skip(f"{script} needs {', '.join(missing)}")
    out = tmp_path / "figures.json"
    cmd = [sys.executable, os.path.join(REPO, "bench", script), "--smoke", "--json", str(out)]
    if script == "bench_speed_accuracy.py":
        cmd += ["--out", str(tmp_path)]
    r = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"{script} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert line in r.stdout, f"{script} printed no '{line}' line:\n{r.stdout[-2000:]}"
    figures = json.loads(out.read_text())
    assert all(k in figures for k in keys), (script, sorted(figures))
    if "context" in figures:
        ctx = figures["context"]
        assert ctx["threads"] >= 1 and ctx["versions"]["vitrail"] and ctx["versions"]["numpy"]
    if script == "bench_speed_accuracy.py":
        for chart in ("recovery_speed_accuracy.png", "relight_speed_accuracy.png"):
            assert (tmp_path / chart).exists(), chart


def test_every_benchmark_has_a_smoke_run():
    """A benchmark added to bench/ without a smoke run here fails this test."""
    scripts = sorted(f for f in os.listdir(os.path.join(REPO, "bench")) if f.startswith("bench_") and f.endswith(".py"))
    assert scripts == sorted(b[0] for b in BENCHMARKS)
