"""``vitrail calibrate`` and capture manifests that name calibration frames: the frames to show,
a calibration from photographs (EXR files listed in the manifest), the geometry that
``vitrail recover --manifest`` then uses, and the errors on the way (pending calibration, wrong
frame count, a map file that does not fit the camera)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("cv2")
pytest.importorskip("scipy")

import vitrail  # noqa: E402
import vitrail.simulate as sim  # noqa: E402
from test_calibration import CAMERA, LIGHT, simulate, true_homography  # noqa: E402
from vitrail.cli import main  # noqa: E402


class _Counting:
    """A stack source that records the height of every region read."""

    def __init__(self, source, reads):
        self.source, self.reads = source, reads
        self.frames, self.size, self.channels = source.frames, source.size, source.channels

    def read(self, frame, x, y, width, height):
        self.reads.append(height)
        return self.source.read(frame, x, y, width, height)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_write_patterns_round_trips_through_srgb_png(tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "--write-patterns", tmp_path / "frames", "--light", 16, 12, "-q")
    assert code == 0, err
    names = vitrail.calibration_frame_names((16, 12))
    files = sorted(os.listdir(tmp_path / "frames"))
    assert files == [f"cal_{q:03d}_{n}.png" for q, n in enumerate(names)]
    patterns = vitrail.calibration_patterns((16, 12))
    for q in (0, 1, len(names) - 1):
        img = vitrail.read_image(str(tmp_path / "frames" / files[q]))
        assert img.shape == (12, 16, 3)
        linear = vitrail.convert_color_space(img, "sRGB", "Linear Rec.709")
        np.testing.assert_allclose(linear[..., 1], patterns[q, ..., 0], atol=2e-4)  # 16-bit, what the screen emits
    code, _, err = run(capsys, "calibrate", "--write-patterns", tmp_path / "x")
    assert code == 2 and "--light" in err


@pytest.fixture(scope="module")
def capture_folder(tmp_path_factory):
    """A capture of a tilted camera (the test_calibration model): calibration photographs and 60
    training pairs of glass seen through the same homography, as EXR files, and a manifest."""
    root = tmp_path_factory.mktemp("tilted")
    rng = np.random.default_rng(16)
    Lc = vitrail.calibration_patterns(LIGHT)
    Yc, truth, _ = simulate(Lc, rng, noise=0.002)
    os.makedirs(root / "cal")
    for q, frame in enumerate(Yc):
        vitrail.write_image(str(root / "cal" / f"cal_{q:03d}.exr"), frame)
    g = vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=5, homography=true_homography())
    glass = sim.glass(g, channels=3, material="heterogeneous", seed=3)
    L = sim.patterns("gaussian", 60, LIGHT, channels=3, seed=4)
    L = np.abs(L).astype(np.float32)
    Y = sim.observe(glass.ltm, L, noise=None)
    os.makedirs(root / "obs")
    os.makedirs(root / "light")
    pairs = []
    for p in range(len(L)):
        vitrail.write_image(str(root / "obs" / f"obs_{p:03d}.exr"), Y[p])
        vitrail.write_image(str(root / "light" / f"light_{p:03d}.exr"), L[p])
        pairs.append(f'[[pairs]]\nobservation = "obs/obs_{p:03d}.exr"\nillumination = "light/light_{p:03d}.exr"\n')
    text = ('[geometry]\nwindow = 5\n\n[calibration]\nframes = "cal/cal_*.exr"\n\n' + "\n".join(pairs))
    (root / "capture.toml").write_text(text)
    return root, glass, g, truth, L, Y


def test_manifest_calibration_then_recovery(capture_folder, capsys, tmp_path, monkeypatch):
    root, glass, g, truth, L, Y = capture_folder
    manifest = root / "capture.toml"
    m = vitrail.load_manifest(manifest)
    assert m.calibration["pending"] and len(m.calibration["frames"]) == len(vitrail.calibration_frame_names(LIGHT))
    assert m.calibration["output"] == str(root / "calibration")
    with pytest.raises(ValueError, match="vitrail calibrate"):
        _ = m.geometry
    code, out, _ = run(capsys, "manifest", "check", manifest)
    assert code == 0 and "pending" in out

    # Recovery before calibration says what to do.
    code, _, err = run(capsys, "recover", "--manifest", manifest, "-o", tmp_path / "early.exr", "-q")
    assert code == 2 and "vitrail calibrate --manifest" in err and not (tmp_path / "early.exr").exists()

    # The frames as a stack source (read row block by row block) calibrate exactly as in memory.
    source = m.calibration_frames()
    assert source.frames == len(vitrail.calibration_frame_names(LIGHT)) and tuple(source.size) == CAMERA
    patterns = vitrail.calibration_patterns(LIGHT)
    whole = vitrail.calibrate(source.read_all(), patterns, window=5)
    reads = []
    monkeypatch.setattr(vitrail.calibration, "_BLOCK_ELEMENTS", CAMERA[0] * len(patterns) * 3 * 7)  # 7 rows a block
    streamed = vitrail.calibrate(_Counting(source, reads), patterns, window=5)
    assert max(reads) == 7 and len(reads) == 2 * len(patterns) * -(-CAMERA[1] // 7)  # 2 passes
    np.testing.assert_array_equal(streamed.map, whole.map)
    np.testing.assert_array_equal(streamed.confidence, whole.confidence)

    code, out, err = run(capsys, "calibrate", "--manifest", manifest)
    assert code == 0, err
    assert "model          homography" in out
    for f in ("calibration.json", "map.exr", "map.png"):
        assert (root / "calibration" / f).is_file()
    report = json.loads((root / "calibration" / "calibration.json").read_text())
    assert report["model"] == "homography" and report["median_residual"] < 0.05

    m = vitrail.load_manifest(manifest)
    assert not m.calibration["pending"]
    got = m.geometry
    assert got.map_kind == "homography" and got.window == 5
    # The calibrated map lands within a few hundredths of a light pixel of the truth.
    ok = np.isfinite(truth[..., 0])
    err_px = np.linalg.norm(got.light_positions()[ok] - truth[ok], axis=-1)
    assert np.median(err_px) < 0.02, np.median(err_px)

    code, out, err = run(capsys, "recover", "--manifest", manifest, "-o", tmp_path / "window.exr", "-q")
    assert code == 0, err
    ltm = vitrail.load(tmp_path / "window.exr")
    assert ltm.geometry == got.with_window(5)
    # Relit under an unseen light, the recovery through the calibrated map is as good as through
    # the true homography (the same solver, the same data).
    oracle = vitrail.recover_banded(Y, L, g)
    light = np.abs(sim.patterns("gaussian", 1, LIGHT, channels=3, seed=99)[0]).astype(np.float32)
    ref = glass.ltm.relight(light)

    def psnr(x):
        return 10 * np.log10(ref.max() ** 2 / np.mean((x - ref) ** 2))

    calibrated = psnr(ltm.relight(light))
    assert calibrated > psnr(oracle.relight(light)) - 1.0
    assert calibrated > 30
    # Affine-only recovery: the best affine map to the calibrated one drifts by up to ~1.7 light
    # px across the frame, and the glass's 5x5 transport slips out of its window.
    seen = got.light_mask() & np.all((pos := got.light_positions()) >= 0, axis=-1) & \
        (pos[..., 0] < LIGHT[0]) & (pos[..., 1] < LIGHT[1])
    ys, xs = np.mgrid[0:CAMERA[1], 0:CAMERA[0]] + 0.5
    A = np.stack([xs[seen], ys[seen], np.ones(seen.sum())], axis=1)
    coef = np.linalg.lstsq(A, pos[seen], rcond=None)[0]
    affine = vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=5,
                                  affine=tuple(coef[:, 0]) + tuple(coef[:, 1]))
    affine_only = psnr(vitrail.recover_banded(Y, L, affine).relight(light))
    assert affine_only < calibrated - 20, (affine_only, calibrated)


def test_explicit_maps_in_the_manifest(capture_folder, tmp_path, capsys):
    root, glass, g, truth, L, Y = capture_folder
    pairs = (root / "capture.toml").read_text().split("\n\n", 2)[2]
    pairs = pairs.replace('"obs/', f'"{root}/obs/').replace('"light/', f'"{root}/light/')
    H = true_homography()
    hom = tmp_path / "hom.toml"
    hom.write_text(f"[geometry]\nwindow = 5\nhomography = {H.reshape(-1).tolist()}\n\n" + pairs)
    m = vitrail.load_manifest(hom)
    assert m.geometry.map_kind == "homography"
    np.testing.assert_array_equal(m.geometry.homography, H)
    # Saved and reloaded, the homography stays.
    m.save(tmp_path / "again.toml")
    assert vitrail.load_manifest(tmp_path / "again.toml").geometry == m.geometry

    # A map file: u, v in the first two channels (NaN: no light plane).
    uv = g.light_positions().astype(np.float32)
    uv[0, 0] = np.nan
    vitrail.write_image(str(tmp_path / "map.exr"), np.dstack([uv, np.zeros_like(uv[..., :1])]))
    mp = tmp_path / "map.toml"
    mp.write_text('[geometry]\nwindow = 5\nmap = "map.exr"\n\n' + pairs)
    gm = vitrail.load_manifest(mp).geometry
    assert gm.map_kind == "dense" and gm.blind_pixels == 1
    np.testing.assert_array_equal(gm.camera_to_light, uv)

    vitrail.write_image(str(tmp_path / "small.exr"), uv[:10])
    bad = tmp_path / "bad.toml"
    bad.write_text('[geometry]\nwindow = 5\nmap = "small.exr"\n\n' + pairs)
    code, _, err = run(capsys, "recover", "--manifest", bad, "-o", tmp_path / "x.exr", "-q")
    assert code != 0 and "small.exr" in err and f"48x10, the camera {CAMERA[0]}x{CAMERA[1]}" in err

    both = tmp_path / "both.toml"
    both.write_text(f'[geometry]\nwindow = 5\nmap = "map.exr"\nhomography = {H.reshape(-1).tolist()}\n\n' + pairs)
    with pytest.raises(vitrail.FormatError, match="at most one of 'affine', 'homography' and 'map'"):
        vitrail.load_manifest(both)
    short = tmp_path / "short.toml"
    short.write_text("[geometry]\nhomography = [1, 0, 0]\n\n" + pairs)
    with pytest.raises(vitrail.FormatError, match="geometry.homography: expected 9 numbers"):
        vitrail.load_manifest(short)


def test_wrong_calibration_frames(capture_folder, tmp_path, capsys):
    root, *_ = capture_folder
    pairs = (root / "capture.toml").read_text().split("\n\n", 2)[2]
    pairs = pairs.replace('"obs/', f'"{root}/obs/').replace('"light/', f'"{root}/light/')
    few = tmp_path / "few.toml"
    frames = [f"{root}/cal/cal_{q:03d}.exr" for q in range(5)]
    few.write_text(f"[calibration]\nframes = {json.dumps(frames)}\n\n" + pairs)
    code, _, err = run(capsys, "calibrate", "--manifest", few, "-q")
    assert code == 2 and "5 calibration frame(s)" in err and "white, black" in err
    none = tmp_path / "none.toml"
    none.write_text('[calibration]\nframes = "nothing_*.exr"\n\n' + pairs)
    with pytest.raises(vitrail.FormatError, match="calibration.frames: no file"):
        vitrail.load_manifest(none)
    code, _, err = run(capsys, "calibrate", "--manifest", root / "capture.toml", "--light", 10, 10, "-q")
    assert code == 2 and "--light" in err
