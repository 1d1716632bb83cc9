"""examples/cathedral_demo.py end to end at tiny sizes (--quick): every output exists and is sane.

One run of the demo as a process (bpy and Cycles included) is shared by the module; a second
run checks that up-to-date stages are skipped and a changed parameter redoes only what depends
on it.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import vitrail

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO = os.path.join(REPO, "examples", "cathedral_demo.py")

pytest.importorskip("bpy")
pytest.importorskip("matplotlib")
pytest.importorskip("tqdm")


def _run(out, *extra, timeout=600):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(os.path.dirname(vitrail.__file__))]
                                        + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    r = subprocess.run([sys.executable, DEMO, "--quick", "--out", str(out), *extra], capture_output=True, text=True,
                       timeout=timeout, env=env, cwd=REPO)
    assert r.returncode == 0, f"demo failed ({r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("cathedral")
    r = _run(out)
    with open(out / "summary.json") as f:
        summary = json.load(f)
    with open(out / "frames" / "frames.json") as f:
        frames = json.load(f)
    return out, r, summary, frames


def _png(path):
    import matplotlib.image as mpimg

    return mpimg.imread(str(path))[..., :3].astype(np.float64)


def _srgb_to_linear(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def test_every_output_exists_and_reads_back(demo):
    out, r, summary, frames = demo
    for name in ("contact_sheet.png", "summary.md", "summary.json", "window.exr", "dictionary.exr"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    n = summary["config"]["anim_frames"]
    pngs = sorted((out / "frames").glob("frame_*.png"))
    assert len(pngs) == n == len(frames["records"])
    h, w = summary["config"]["resolution"][1], summary["config"]["resolution"][0]
    assert _png(pngs[0]).shape == (h, w, 3)
    charts = sorted(p.name for p in (out / "charts").glob("*.png"))
    for c in ("timelapse_screening.png", "recovery.png", "relight_psnr.png", "dictionary_atoms.png"):
        assert c in charts
    # The LTM container and the dictionary read back through the library, with the demo's sizes.
    ltm = vitrail.load(str(out / "window.exr"))
    assert isinstance(ltm, vitrail.Ltm)
    cam = summary["config"]["camera"]
    assert tuple(ltm.geometry.camera_size) == (cam, cam)
    D = vitrail.load(str(out / "dictionary.exr"))
    assert isinstance(D, vitrail.Dictionary) and np.asarray(D.atoms).shape[0] == summary["config"]["atoms"]
    # The contact sheet holds every frame: it is larger than one frame in both directions or in one.
    sheet = _png(out / "contact_sheet.png")
    assert sheet.shape[0] * sheet.shape[1] > n * h * w
    # Progress and the timing table were printed.
    assert "[6/9] rendering" in r.stdout and "total" in r.stdout


def test_frames_change_over_the_day(demo):
    out, _, _, frames = demo
    recs = frames["records"]
    first, last = _png(out / recs[0]["path"]), _png(out / recs[-1]["path"])
    assert np.abs(first - last).mean() > 0.01
    for a, b in zip(recs, recs[1:]):   # the sky turns and the camera moves: every frame differs
        assert a["sky_rotation"] != b["sky_rotation"] and a["camera_y"] != b["camera_y"]
        assert np.abs(_png(out / a["path"]) - _png(out / b["path"])).mean() > 1e-3


def _patch(img, xy, r=1):
    x, y = int(round(xy[0])), int(round(xy[1]))
    h, w = img.shape[:2]
    assert 0 <= x < w and 0 <= y < h, f"point {xy} outside the {w}x{h} frame"
    return img[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].reshape(-1, 3).mean(axis=0)


def test_window_pixels_show_the_relit_colours(demo):
    """Where a window appears in a frame, the render's colour follows the relit glass there: the
    chromaticities of the windows' pixels correlate with those of the relit images."""
    out, _, _, frames = demo
    relit = np.load(out / "stages" / "relit.npz")
    rendered, expected = [], []
    for rec in frames["records"]:
        img = _srgb_to_linear(_png(out / rec["path"]))
        for name, xy in rec["pixels"].items():
            if name.startswith("floor") or xy is None:
                continue
            h, w = img.shape[:2]
            if not (0 <= xy[0] < w and 0 <= xy[1] < h):
                continue
            px, py = rec["window_image_pixels"][name]
            glass = relit[name][rec["frame"] - 1]
            want = glass[int(py) - 1:int(py) + 2, int(px) - 1:int(px) + 2].reshape(-1, 3).mean(axis=0)
            rendered.append(_patch(img, xy))
            expected.append(want)
    rendered, expected = np.array(rendered), np.array(expected)
    assert len(rendered) >= 3
    chroma = lambda c: c / np.maximum(c.sum(axis=1, keepdims=True), 1e-9)  # noqa: E731
    a, b = chroma(rendered).ravel(), chroma(expected).ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.6, (rendered, expected)
    # Brighter glass renders brighter.
    assert np.corrcoef(rendered.sum(1), expected.sum(1))[0, 1] > 0.3


def test_floor_receives_coloured_light(demo):
    """The floor is neutral grey stone and the nave is closed: any colour on it is the glass's light."""
    out, _, _, frames = demo
    tints = []
    for rec in frames["records"]:
        img = _srgb_to_linear(_png(out / rec["path"]))
        h = img.shape[0]
        floor = img[int(0.8 * h):].reshape(-1, 3)
        floor = floor[floor.sum(1) > 1e-3]
        m = floor.mean(axis=0)
        tints.append((m.max() - m.min()) / m.mean())
    assert max(tints) > 0.08, tints
    # ... and the walls would be lit grey under white light: the render is not colourless overall.
    assert min(tints) > 0.0


def test_summary_figures_are_finite_and_sane(demo):
    out, _, summary, _ = demo
    figs = {f["name"]: f for f in summary["figures"]}
    for name, f in figs.items():
        assert isinstance(f["value"], (int, float)) and math.isfinite(f["value"]), name
        assert f["what"], name
    assert figs["dictionary_eq10_snr"]["value"] > figs["dictionary_eq7_snr"]["value"]  # P < nu: the prior helps
    assert figs["relight_psnr_mean"]["value"] > 15.0
    assert 0 < figs["file_bytes"]["value"] < summary["stages"]["recovery"]["banded_float32_bytes"]
    assert figs["render_seconds_per_frame"]["value"] > 0
    s = summary["stages"]["screening"]
    planted = summary["stages"]["timelapse"]["planted"]
    assert planted and set(map(int, planted)) <= set(s["found"]), "a planted frame was not rejected"
    assert not s["missed"]
    assert s["kept"] + s["rejected"] == summary["stages"]["timelapse"]["frames"]
    md = (out / "summary.md").read_text()
    for name in figs:
        assert name in md


def test_rerun_skips_up_to_date_stages_and_redoes_what_changed(demo, tmp_path):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(demo[0], out, copy_function=shutil.copy2)   # keeps mtimes; the shared run stays as it was
    mtime = (out / "window.exr").stat().st_mtime_ns
    r = _run(out)
    assert r.stdout.count("up to date, skipped") == 8  # all but the summary
    assert (out / "window.exr").stat().st_mtime_ns == mtime
    # Fewer animation frames: relighting, rendering and what follows are redone, the recovery is not.
    r = _run(out, "--frames", "2", "--tier-charts", "none")
    assert "[4/9] recovering the window's LTM tile by tile: up to date" in r.stdout
    assert "[6/9] rendering the nave with Cycles ..." in r.stdout
    assert (out / "window.exr").stat().st_mtime_ns == mtime
    with open(out / "frames" / "frames.json") as f:
        assert len(json.load(f)["records"]) == 2
