"""The `vitrail` command line (vitrail.cli), run in-process through main() and once as a process."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import vitrail
from vitrail import cli
from vitrail.cli._progress import Progress

CAMERA, LIGHT, P = ("16", "16"), ("8", "8"), "90"


def run(capsys, *argv):
    """main(argv) -> (exit code, stdout, stderr)."""
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def acquisition(tmp_path_factory):
    """A simulated acquisition (camera 16x16, light 8x8, P=90) in a module-wide folder."""
    d = tmp_path_factory.mktemp("sim")
    code = cli.main(["simulate", "--out", str(d), "--camera", *CAMERA, "--light", *LIGHT, "--patterns", P,
                     "--seed", "3", "-q"])
    assert code == 0
    return d


def test_module_help_runs_as_a_process():
    r = subprocess.run([sys.executable, "-m", "vitrail", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for name in ("simulate", "learn", "recover", "relight", "info"):
        assert name in r.stdout


@pytest.mark.parametrize("cmd", ["simulate", "learn", "recover", "relight", "info"])
def test_every_command_has_help(capsys, cmd):
    code, out, _ = run(capsys, cmd, "--help")
    assert code == 0
    assert f"usage: vitrail {cmd}" in out
    assert "--out" in out or cmd == "info"


def test_usage_errors_exit_2(capsys):
    code, _, err = run(capsys)
    assert code == 2 and "vitrail" in err
    code, _, err = run(capsys, "simulate", "--out", "x", "--window", "8")
    assert code == 2 and "vitrail simulate: error:" in err and "odd" in err


def test_simulate_writes_the_manifest(acquisition):
    m = json.loads((acquisition / "manifest.json").read_text())
    assert m["patterns"] == 90 and m["camera_size"] == [16, 16] and m["light_size"] == [8, 8] and m["window"] == 9
    Y = np.load(acquisition / m["observations"])
    L = np.load(acquisition / m["illuminations"])
    assert Y.dtype == np.float32 and L.dtype == np.float32
    assert Y.shape == (90, 16, 16, 3) and L.shape == (90, 8, 8, 1)
    assert m["observations_shape"] == list(Y.shape)
    truth = vitrail.load(str(acquisition / m["truth"]))
    assert truth.geometry.camera_size == (16, 16)


def test_end_to_end_recover_info_relight(capsys, acquisition, tmp_path):
    out = tmp_path / "ltm.exr"
    code, _, err = run(capsys, "recover", "--observations", acquisition / "observations.npy",
                       "--illuminations", acquisition / "patterns.npy", "--camera", *CAMERA, "--light", *LIGHT,
                       "--window", 9, "--out", out, "--threads", 2)
    assert code == 0, err
    ltm = vitrail.load(str(out))
    truth = vitrail.load(str(acquisition / "truth.exr"))
    assert ltm.kind == "banded"
    assert vitrail.snr(truth, ltm) > 10

    code, text, err = run(capsys, "info", out, "--json")
    assert code == 0, err
    info = json.loads(text)
    assert info["kind"] == "banded" and info["window"] == 9 and info["camera_size"] == [16, 16]
    assert info["metadata"]["patterns"] == 90

    code, text, _ = run(capsys, "info", out)
    assert code == 0 and "banded" in text and "parts:" in text and "window" in text
    # A banded file of window 9: its storage line compares it with the float32 band it stores.
    store = vitrail.storage_report(str(out))
    assert f"{store['ratio']:.3f} of the float32 band" in text and 0 < store["ratio"] < 1.5

    light = np.random.default_rng(0).random((8, 8, 3), dtype=np.float32)
    np.save(tmp_path / "light.npy", light)
    code, _, err = run(capsys, "relight", out, "--light", tmp_path / "light.npy", "--out", tmp_path / "y.npy")
    assert code == 0, err
    y = np.load(tmp_path / "y.npy")
    assert y.dtype == np.float32
    np.testing.assert_array_equal(y, ltm.relight(light))

    code, _, err = run(capsys, "relight", out, "--light", tmp_path / "light.npy", "--out", tmp_path / "y.png",
                       "--exposure", "-1")
    assert code == 0, err
    import matplotlib.image as mpimg
    assert mpimg.imread(str(tmp_path / "y.png")).shape[:2] == (16, 16)


def test_learn_then_sparse_recovery_from_manifest(capsys, acquisition, tmp_path):
    d = tmp_path / "dict.exr"
    code, _, err = run(capsys, "learn", acquisition / "truth.exr", "--atoms", 16, "--epochs", 2, "--shift", 1,
                       "--out", d, "--material", "test glass")
    assert code == 0, err
    D = vitrail.load_dictionary_exr(str(d))
    assert D.size == 16 and D.window == 9

    out = tmp_path / "coded.exr"
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--mu", "auto", "--shift", 1, "--out", out)
    assert code == 0, err
    ltm = vitrail.load(str(out))
    assert ltm.kind == "coded" and ltm.geometry.window == 11
    code, text, _ = run(capsys, "info", out, "--json")
    info = json.loads(text)
    assert info["kind"] == "coded" and info["atom_count"] == 16 and info["terms"] > 0

    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--mu", "0.9", "--shift", 0, "--coupled", "--out", tmp_path / "c.exr")
    assert code == 0, err

    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--mu", "bogus", "--out", tmp_path / "bad.exr")
    assert code == 2 and "--mu" in err and not (tmp_path / "bad.exr").exists()

    # --ensemble: the mean of N recoveries from frame subsets, in memory only.
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--shift", 0, "--ensemble", 2, "--out", tmp_path / "e.exr")
    assert code == 0, err
    md = vitrail.load(str(tmp_path / "e.exr")).metadata
    assert md["ensemble_members"] == 2 and md["ensemble_subsets"].count(";") == 1
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--ensemble", 2, "--tile", 8, "--out", tmp_path / "et.exr")
    assert code == 2 and "--ensemble runs in memory" in err and not (tmp_path / "et.exr").exists()
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--dictionary", d,
                       "--ensemble", "some", "--out", tmp_path / "eb.exr")
    assert code == 2 and "--ensemble" in err and "'some'" in err and not (tmp_path / "eb.exr").exists()


def test_bad_shape_names_the_file(capsys, acquisition, tmp_path):
    bad = tmp_path / "observations.npy"
    np.save(bad, np.zeros((3, 4), np.float32))
    code, _, err = run(capsys, "recover", "--observations", bad, "--illuminations", acquisition / "patterns.npy",
                       "--out", tmp_path / "x.exr")
    assert code == 2
    assert err.startswith("vitrail recover: error:")
    assert "observations.npy: expected shape (P, H, W, C), got (3, 4)" in err
    assert not (tmp_path / "x.exr").exists()

    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--camera", 8, 8,
                       "--out", tmp_path / "x.exr")
    assert code == 2 and "observations.npy" in err and "8x8" in err

    code, _, err = run(capsys, "recover", "--observations", acquisition / "observations.npy",
                       "--out", tmp_path / "x.exr")
    assert code == 2 and "--illuminations" in err

    np.save(tmp_path / "small.npy", np.ones((3, 3, 1), np.float32))
    code, _, err = run(capsys, "relight", acquisition / "truth.exr", "--light", tmp_path / "small.npy",
                       "--out", tmp_path / "y.npy")
    assert code == 2 and "small.npy" in err and "(3, 3, 1)" in err


def test_missing_files_are_named(capsys, acquisition, tmp_path):
    missing = tmp_path / "nowhere.npy"
    code, _, err = run(capsys, "recover", "--observations", missing, "--illuminations", acquisition / "patterns.npy",
                       "--out", tmp_path / "x.exr")
    assert code in (1, 2) and str(missing) in err and err.startswith("vitrail recover: error:")
    for argv in (["info", tmp_path / "none.exr"],
                 ["learn", tmp_path / "none.exr", "--out", tmp_path / "d.exr"],
                 ["relight", tmp_path / "none.exr", "--light", missing, "--out", tmp_path / "y.npy"]):
        code, _, err = run(capsys, *argv)
        assert code in (1, 2) and str(argv[1]) in err

    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    code, _, err = run(capsys, "info", tmp_path / "junk.exr")
    assert code == 1 and "junk.exr" in err


class _FakeTty(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("tty", [False, True])
def test_progress_bar_with_and_without_a_terminal(capsys, monkeypatch, acquisition, tmp_path, tty):
    if tty:
        monkeypatch.setattr(sys, "stderr", _FakeTty())
    code = cli.main(["recover", "--manifest", str(acquisition / "manifest.json"), "--out", str(tmp_path / "p.exr")])
    assert code == 0
    assert (tmp_path / "p.exr").exists()
    if tty:
        assert "recover" in sys.stderr.getvalue()  # the bar was drawn


def test_cancel_exits_130_and_writes_nothing(capsys, monkeypatch, acquisition, tmp_path):
    def interrupt(self, fraction):
        raise KeyboardInterrupt

    monkeypatch.setattr(Progress, "__call__", interrupt)
    out = tmp_path / "never.exr"
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--out", out)
    assert code == 130 and "cancelled" in err and not out.exists()

    monkeypatch.setattr(Progress, "__call__", lambda self, fraction: False)  # the library's own cancel
    code, _, err = run(capsys, "recover", "--manifest", acquisition / "manifest.json", "--out", out)
    assert code == 130 and not out.exists()


def test_wrapper_script_exists_and_is_executable():
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    script = os.path.join(root, "scripts", "vitrail")
    assert os.access(script, os.X_OK)
    if os.path.exists(os.path.join(root, ".venv", "bin", "python")):
        r = subprocess.run([script, "info", "--help"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage: vitrail info" in r.stdout, r.stderr


def _cut_in_the_data(src, dst):
    """dst: src cut halfway through its pixel data, headers whole (what an interrupted copy leaves)."""
    info = vitrail.inspect(str(src))
    data = src.read_bytes()
    keep = info["header_bytes"] + (info["file_bytes"] - info["header_bytes"]) // 2
    dst.write_bytes(data[:keep])
    return dst


@pytest.mark.parametrize("kind", ["ltm", "dictionary"])
def test_info_reports_a_truncated_vitrail_file(capsys, acquisition, tmp_path, kind):
    """Issue 15: a truncated LTM (or dictionary) file was described as a plain OpenEXR image, exit 0."""
    if kind == "ltm":
        whole = acquisition / "truth.exr"
    else:
        D = vitrail.learn_dictionary([vitrail.load(str(acquisition / "truth.exr"))], atoms=16, epochs=1)
        whole = tmp_path / "dict.exr"
        vitrail.save_dictionary_exr(D, str(whole), compression="none")
    cut = _cut_in_the_data(whole, tmp_path / f"cut_{kind}.exr")
    # The case of the issue: OpenImageIO reads the whole headers as an image, the library refuses it.
    assert vitrail.image_info(str(cut))["format"] == "openexr"
    with pytest.raises(vitrail.FormatError, match="truncated"):
        vitrail.load(str(cut))
    for extra in ([], ["--json"]):
        code, out, err = run(capsys, "info", cut, *extra)
        assert code == 1, out
        assert out == ""
        assert err.startswith("vitrail info: error:") and str(cut) in err and "truncated" in err


def test_info_still_describes_a_plain_exr_image(capsys, tmp_path):
    plain = tmp_path / "plain.exr"
    vitrail.write_image(str(plain), np.ones((4, 6, 3), np.float32))
    code, out, err = run(capsys, "info", plain)
    assert code == 0, err
    assert "image (openexr)" in out and "6x4 (W x H)" in out and "3 (R, G, B)" in out
    code, out, err = run(capsys, "info", plain, "--json")
    assert code == 0, err
    assert json.loads(out)["format"] == "openexr"


def test_saturation_flag(capsys, acquisition, tmp_path):
    """--saturation: clipped observations are left out by default (auto), kept with 'none', a level
    is honoured, a bad value is a usage error that names the flag; in memory and tile by tile."""
    Y = np.load(acquisition / "observations.npy")
    clip = np.float32(np.percentile(Y, 95))
    np.save(tmp_path / "clipped.npy", np.minimum(Y, clip))
    clipped = int((np.minimum(Y, clip) == clip).sum())
    common = ["recover", "--observations", tmp_path / "clipped.npy", "--illuminations", acquisition / "patterns.npy",
              "--camera", *CAMERA, "--light", *LIGHT, "--window", 9, "--threads", 2, "-q"]
    for extra, expected in (([], clipped), (["--saturation", "none"], 0), (["--saturation", f"{clip * 0.5}"], None),
                            (["--tile", 8], clipped)):
        out = tmp_path / f"ltm{len(extra)}{extra[:1]}.exr".replace("'", "").replace("[", "").replace("]", "")
        code, _, err = run(capsys, *common, "--out", out, *extra)
        assert code == 0, err
        md = vitrail.load(str(out)).metadata
        if expected is None:
            assert md["saturated_observations"] > clipped
        else:
            assert md["saturated_observations"] == expected, (extra, md["saturated_observations"])
        assert ("saturated:" in err) == (md["saturated_observations"] > 0), err
    code, _, err = run(capsys, *common, "--out", tmp_path / "bad.exr", "--saturation", "-3")
    assert code != 0 and "--saturation" in err
