"""A new user recovers from a folder of images and a manifest with the command line alone.

A simulated slab (vitrail.simulate) is photographed: observations written as EXR files (and, in a
second capture, as 16-bit sRGB PNG exposure brackets), illuminations as 16-bit sRGB PNGs. The CLI
runs as a subprocess: `vitrail manifest init`, `manifest check`, `recover --manifest` (in memory and
tiled), `relight --color-space --preview`; the recovered LTM's SNR is checked against the truth."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim

CAMERA, LIGHT, WINDOW, P = (16, 16), (8, 8), 5, 40


def vitrail_cli(*argv, cwd=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return subprocess.run([sys.executable, "-m", "vitrail", *map(str, argv)], capture_output=True, text=True,
                          timeout=120, env=env, cwd=cwd)


class _Result:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def in_process(capsys, *argv):
    """cli.main in this process (the subprocess runs are the new user's test): quicker, same code path."""
    from vitrail import cli

    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return _Result(code, out, err)


def srgb(linear):
    rgb = np.repeat(linear, 3, axis=2) if linear.shape[2] == 1 else linear
    enc = vitrail.convert_color_space(np.ascontiguousarray(rgb, np.float32), "Linear Rec.709", "sRGB")
    return enc[:, :, :1] if linear.shape[2] == 1 else enc


def band_snr(truth_band, band):
    return 20 * np.log10(np.linalg.norm(truth_band) / np.linalg.norm(truth_band - band))


@pytest.fixture(scope="module")
def shoot(tmp_path_factory):
    g = vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=WINDOW)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=1).ltm
    L = sim.patterns("uniform", P, light_size=LIGHT, channels=1, seed=2)
    Y = sim.observe(truth, L, noise=0.01, seed=3)
    d = tmp_path_factory.mktemp("shots")
    for p in range(P):
        vitrail.write_image(d / f"obs_{p:03d}.exr", Y[p])
        vitrail.write_image(d / f"light_{p:03d}.png", srgb(L[p]), pixel_type="uint16")
    return d, truth, Y, L, g


def test_new_user_recovers_from_a_folder(shoot, tmp_path):
    d, truth, Y, L, g = shoot
    r = vitrail_cli("manifest", "init", d, "--observations", "obs_*.exr", "--illuminations", "light_*.png",
                    "--window", WINDOW, "-o", tmp_path / "capture.toml")
    assert r.returncode == 0, r.stderr
    assert f"{P} pair(s), camera 16x16, light 8x8, window 5" in r.stdout
    r = vitrail_cli("manifest", "check", tmp_path / "capture.toml")
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
    r = vitrail_cli("recover", "--manifest", tmp_path / "capture.toml", "-o", tmp_path / "window.exr")
    assert r.returncode == 0, r.stderr
    ltm = vitrail.load(str(tmp_path / "window.exr"))
    snr = vitrail.snr(truth, ltm)
    direct = vitrail.snr(truth, vitrail.recover_banded(Y, L, g))
    assert snr > 25, snr  # eq. (7) at 1 % noise, P = 40 > nu = 25
    assert abs(snr - direct) < 0.05, (snr, direct)  # the files lose nothing that matters (16-bit lights)
    assert vitrail.inspect(str(tmp_path / "window.exr"))["color_space"] == "Linear Rec.709"

    # Tiled, out-of-core: the same LTM, reading each tile's region of every file.
    r = vitrail_cli("recover", "--manifest", tmp_path / "capture.toml", "-o", tmp_path / "tiled.exr", "--tile", 8)
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(vitrail.load(str(tmp_path / "tiled.exr")).band(), ltm.band(), rtol=1e-5, atol=1e-7)

    # Relight into ACEScg under a PNG light, with a preview through the display/view.
    r = vitrail_cli("relight", tmp_path / "window.exr", "--light", d / "light_003.png", "-o", tmp_path / "y.exr",
                    "--colorspace", "ACEScg", "--preview", tmp_path / "y.png")
    assert r.returncode == 0, r.stderr
    light = vitrail.read_image(d / "light_003.png")
    light = vitrail.convert_color_space(np.repeat(light, 3, axis=2), "sRGB", "Linear Rec.709")[:, :, :1]
    expect = vitrail.convert_color_space(ltm.relight(np.ascontiguousarray(light)), "Linear Rec.709", "ACEScg")
    np.testing.assert_allclose(vitrail.read_image(tmp_path / "y.exr"), expect, rtol=1e-4, atol=1e-6)
    assert vitrail.image_info(tmp_path / "y.exr")["color_space"] == "ACEScg"
    preview = vitrail.read_image(tmp_path / "y.png")
    shown = vitrail.to_display(expect, src="ACEScg", display="sRGB", view="Standard")
    assert np.max(np.abs(np.round(preview * 255) - np.round(shown * 255))) <= 1


def test_working_space_is_recorded_and_applied(shoot, tmp_path, capsys):
    d, truth, Y, L, g = shoot
    assert in_process(capsys, "manifest", "init", d, "--observations", "obs_*.exr", "--illuminations", "light_*.png",
                       "--window", WINDOW, "--working-space", "Linear Rec.2020",
                       "-o", tmp_path / "c.json").returncode == 0
    r = in_process(capsys, "recover", "--manifest", tmp_path / "c.json", "-o", tmp_path / "w.exr", "-q")
    assert r.returncode == 0 and r.stdout == "", r.stderr
    assert vitrail.inspect(str(tmp_path / "w.exr"))["color_space"] == "Linear Rec.2020"
    # Observations converted by the Rec.709 -> Rec.2020 matrix M: the recovered T is M T (per window cell).
    M = vitrail.convert_color_space(np.eye(3, dtype=np.float32), "Linear Rec.709", "Linear Rec.2020").T
    expect = np.einsum("rc,yxcij->yxrij", M, truth.band())
    assert band_snr(expect, vitrail.load(str(tmp_path / "w.exr")).band()) > 25
    # The tiled, out-of-core path records the same working space.
    r = in_process(capsys, "recover", "--manifest", tmp_path / "c.json", "-o", tmp_path / "wt.exr", "--tile", "8", "-q")
    assert r.returncode == 0, r.stderr
    assert vitrail.inspect(str(tmp_path / "wt.exr"))["color_space"] == "Linear Rec.2020"


def test_bracketed_png_capture(shoot, tmp_path, capsys):
    d, truth, Y, L, g = shoot
    scale = np.float32(2.0 / Y.max())  # up to 2: saturated at EV 0, not at EV -2
    lines = ['working_space = "Linear Rec.709"', "[geometry]", "window = 5"]
    for p in range(P):
        files = []
        for ev in (-2, 0, 2):
            name = f"b_{p:03d}_{ev + 2}.png"
            vitrail.write_image(tmp_path / name, srgb(np.clip(Y[p] * scale * np.float32(2.0 ** ev), 0, 1)),
                                pixel_type="uint16")
            files.append(f'{{ file = "{name}", ev = {ev} }}')
        lines += ["[[pairs]]", f'illumination = "{d / f"light_{p:03d}.png"}"',
                  f"observation = {{ bracket = [{', '.join(files)}] }}"]
    (tmp_path / "b.toml").write_text("\n".join(lines) + "\n")
    r = in_process(capsys, "recover", "--manifest", tmp_path / "b.toml", "-o", tmp_path / "b.exr")
    assert r.returncode == 0, r.stderr
    band = vitrail.load(str(tmp_path / "b.exr")).band() / scale
    assert band_snr(truth.band(), band) > 25


def test_problems_are_one_message_naming_the_file(shoot, tmp_path, capsys):
    d, *_ = shoot
    text = "[geometry]\nwindow = 5\n[[pairs]]\n" \
           f'observation = "{d / "obs_000.exr"}"\nillumination = "{tmp_path / "missing.png"}"\n'
    (tmp_path / "m.toml").write_text(text)
    for argv in (("manifest", "check", tmp_path / "m.toml"),
                 ("recover", "--manifest", tmp_path / "m.toml", "-o", tmp_path / "x.exr")):
        r = in_process(capsys, *argv)
        assert r.returncode == 1, r.stderr
        assert r.stderr.count("\n") == 1 and "error:" in r.stderr
        assert "missing.png" in r.stderr and "no such file" in r.stderr
    assert not (tmp_path / "x.exr").exists()
    r = in_process(capsys, "manifest", "init", d, "--observations", "obs_*.exr", "--illuminations", "nothing_*",
                    "-o", tmp_path / "n.toml")
    assert r.returncode == 2 and "no file matches the illuminations pattern 'nothing_*'" in r.stderr
    r = in_process(capsys, "recover", "--manifest", tmp_path / "m.toml", "-o", tmp_path / "x.exr", "--method", "sparse")
    assert r.returncode == 2 and "--dictionary" in r.stderr


def test_info_describes_image_files(shoot, capsys):
    d, *_ = shoot
    r = in_process(capsys, "info", d / "light_000.png")
    assert r.returncode == 0 and "image (png)" in r.stdout and "8x8" in r.stdout and "uint16" in r.stdout
    r = in_process(capsys, "info", d / "obs_000.exr", "--json")
    assert r.returncode == 0 and '"channels": 3' in r.stdout


@pytest.mark.parametrize("cmd", [("manifest", "init"), ("manifest", "check"), ("recover",), ("relight",)])
def test_help_explains_the_options(cmd):
    from vitrail import cli
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main([*cmd, "--help"]) == 0
    text = out.getvalue()
    assert f"usage: vitrail {' '.join(cmd)}" in text
    if cmd == ("recover",):
        assert "--manifest" in text and "--tile" in text and "--method" in text
    if cmd == ("relight",):
        assert "--colorspace" in text and "--preview" in text


def test_cancel_while_reading_images_exits_130(shoot, tmp_path, capsys, monkeypatch):
    from vitrail.cli._progress import Progress

    d, *_ = shoot
    assert in_process(capsys, "manifest", "init", d, "--observations", "obs_*.exr", "--illuminations", "light_*.png",
                      "--window", WINDOW, "-o", tmp_path / "c.toml").returncode == 0

    def interrupt(self, fraction):
        raise KeyboardInterrupt

    monkeypatch.setattr(Progress, "__call__", interrupt)
    r = in_process(capsys, "recover", "--manifest", tmp_path / "c.toml", "-o", tmp_path / "never.exr")
    assert r.returncode == 130 and "cancelled" in r.stderr and not (tmp_path / "never.exr").exists()


def test_plan_reads_a_capture_manifests_illuminations(shoot, tmp_path, capsys):
    """`vitrail plan --manifest`: the manifest's window and illuminations (as read from the files,
    linearised), the same plan as plan_capture on them."""
    d, truth, Y, L, g = shoot
    r = vitrail_cli("manifest", "init", d, "--observations", "obs_*.exr", "--illuminations", "light_*.png",
                    "--window", WINDOW, "-o", tmp_path / "capture.toml")
    assert r.returncode == 0, r.stderr
    res = in_process(capsys, "plan", "--manifest", tmp_path / "capture.toml", "--json")
    assert res.returncode == 0, res.stderr
    plan = json.loads(res.stdout)
    assert plan["frames"] == P and plan["window"] == WINDOW
    _, Lm = vitrail.load_manifest(str(tmp_path / "capture.toml")).read_stacks()
    expected = vitrail.plan_capture(Lm, g)
    for k, v in expected.expected_db.items():
        assert plan["expected_db"][k] == pytest.approx(v, abs=1e-9)
    assert plan["resolved"] == expected.resolved == min(P, WINDOW * WINDOW)
