"""Calibration of the camera-to-light map (vitrail.calibration, issue 16 items 2 and 4).

The captures are simulated here, independently of the decoder: a light plane seen through a
perspective homography (a camera tilted 25 degrees, not affine) and optionally barrel distortion
in a division model (the fit's polynomial model only approximates it), each camera pixel a
2 x 2 supersampled Gaussian blur of the light pixels (the glass), times a per-pixel RGB gain
(coloured glass with dark lead lines), plus ambient light and noise. Camera pixels off the light
plane see only the ambient light.
"""
from __future__ import annotations

import json
import re
import math
import os
import shutil
import subprocess

import numpy as np
import pytest

import vitrail

cv2 = pytest.importorskip("cv2")
pytest.importorskip("scipy")

LIGHT = (32, 24)  # (W_l, H_l)
CAMERA = (48, 40)  # (W_c, H_c)
OPAQUE = (slice(18, 21), slice(22, 25))  # camera rows, columns with no transmission


def _rotation(ax, ay):
    cx, sx, cy, sy = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay)
    return np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])


def true_homography(tilt_deg=25.0):
    """Camera -> light homography of a pinhole camera tilted `tilt_deg` about x (and 10 deg about y)
    from the light plane's normal, scaled so that the plane fills the camera with a margin."""
    W, H = LIGHT
    R = _rotation(math.radians(tilt_deg), math.radians(10.0))
    t = np.array([-W / 2, -H / 2, 0.0]) @ R.T * -1 + [0, 0, 60.0]  # plane centre on the optical axis
    P = np.column_stack([R[:, 0], R[:, 1], t - R @ [0, 0, 0]])  # plane (X, Y, 1) -> camera rays
    P = P @ np.array([[1, 0, -W / 2], [0, 1, -H / 2], [0, 0, 1]])  # light (u, v) measured from the corner
    corners = np.array([[0, 0, 1], [W, 0, 1], [W, H, 1], [0, H, 1]], float)
    proj = (P @ corners.T).T
    proj = proj[:, :2] / proj[:, 2:]
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    scale = min((CAMERA[0] - 8) / (hi - lo)[0], (CAMERA[1] - 8) / (hi - lo)[1])
    S = np.array([[scale, 0, 4 - lo[0] * scale], [0, scale, 4 - lo[1] * scale], [0, 0, 1]])
    Hlc = S @ P  # light -> camera
    Hcl = np.linalg.inv(Hlc)
    return Hcl / Hcl[2, 2]


def true_map(points, Hcl, kappa=0.0):
    """Light (u, v) of camera positions (..., 2): division-model distortion about the camera centre, then Hcl."""
    c = np.array(CAMERA) / 2.0
    s = max(CAMERA) / 2.0
    q = (points - c) / s
    q = q / (1 + kappa * (q ** 2).sum(axis=-1, keepdims=True))
    p = c + s * q
    w = Hcl[2, 0] * p[..., 0] + Hcl[2, 1] * p[..., 1] + Hcl[2, 2]
    return np.stack([(Hcl[0, 0] * p[..., 0] + Hcl[0, 1] * p[..., 1] + Hcl[0, 2]) / w,
                     (Hcl[1, 0] * p[..., 0] + Hcl[1, 1] * p[..., 1] + Hcl[1, 2]) / w], axis=-1)


def simulate(patterns, rng, *, kappa=0.0, sigma=1.0, noise=0.003, ambient=0.01):
    """Observed (Q, H_c, W_c, 3) of `patterns` and the truth: (map (H_c, W_c, 2) at pixel centres, gain)."""
    Wc, Hc = CAMERA
    W, H = LIGHT
    Hcl = true_homography()
    ys, xs = np.mgrid[0:Hc, 0:Wc]
    centres = np.stack([xs + 0.5, ys + 0.5], axis=-1).astype(float)
    truth = true_map(centres, Hcl, kappa)
    # Transport rows: 2 x 2 sub-samples of each camera pixel, Gaussian over light pixel centres,
    # normalised over the unbounded plane (so light off the plane's edge is simply missing).
    jc, ic = np.arange(W) + 0.5, np.arange(H) + 0.5
    T = np.zeros((Hc * Wc, H * W))
    for dy in (-0.25, 0.25):
        for dx in (-0.25, 0.25):
            pos = true_map(centres + [dx, dy], Hcl, kappa).reshape(-1, 2)
            gu = np.exp(-0.5 * ((pos[:, :1] - jc[None]) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
            gv = np.exp(-0.5 * ((pos[:, 1:] - ic[None]) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
            T += (gv[:, :, None] * gu[:, None, :]).reshape(len(pos), -1) / 4
    # Stained glass: pieces of colour in light-plane space, dark lead lines between them.
    colours = rng.uniform(0.15, 1.0, size=(16, 3))
    u, v = truth[..., 0], truth[..., 1]
    piece = (np.floor(u / 9).astype(int) * 5 + np.floor(v / 7).astype(int)) % 16
    gain = colours[piece]
    lead = (np.abs(u / 9 - np.round(u / 9)) * 9 < 0.4) | (np.abs(v / 7 - np.round(v / 7)) * 7 < 0.4)
    gain[lead] *= 0.08
    gain[OPAQUE] = 0.0  # a patch of opaque paint: sees no light
    Lq = patterns[..., 0].reshape(len(patterns), -1)
    clean = (Lq @ T.T).reshape(len(patterns), Hc, Wc, 1) * gain[None] + ambient
    Y = clean + noise * rng.standard_normal(clean.shape)
    return Y.astype(np.float32), truth, lead


@pytest.fixture(scope="module")
def capture():
    rng = np.random.default_rng(1616)
    L = vitrail.calibration_patterns(LIGHT)
    Y, truth, lead = simulate(L, rng)
    return L, Y, truth, lead


@pytest.fixture(scope="module")
def calibrated(capture):
    L, Y, _, _ = capture
    return vitrail.calibrate(Y, L, window=5)


def on_plane(truth, border=0.0):
    u, v = truth[..., 0], truth[..., 1]
    return (u >= border) & (u < LIGHT[0] - border) & (v >= border) & (v < LIGHT[1] - border)


def inner(truth, border):
    """On the plane at least `border` light pixels from its edge, off the opaque patch."""
    m = on_plane(truth, border)
    m[OPAQUE] = False
    return m


def centres():
    ys, xs = np.mgrid[0:CAMERA[1], 0:CAMERA[0]]
    return np.stack([xs + 0.5, ys + 0.5], axis=-1).astype(np.float64)


def gray_decode(bits):
    """Binary value of Gray-code bit planes, most significant first (an independent decoder)."""
    value = np.zeros_like(bits[0], dtype=np.int64)
    b = np.zeros_like(value)
    for g in bits:
        b = b ^ g.astype(np.int64)
        value = 2 * value + b
    return value


# -- patterns ------------------------------------------------------------------------------


def test_patterns_shape_values_and_determinism():
    L = vitrail.calibration_patterns(LIGHT)
    names = vitrail.calibration_frame_names(LIGHT)
    # 32 columns / period 8 = 4 codes -> 2 bits + the half-period bit; 24 rows -> 3 codes, same.
    assert L.shape == (2 + 2 * (2 * 3 + 4), 24, 32, 1) and L.dtype == np.float32
    assert len(names) == len(L) and names[:4] == ["white", "black", "u.gray2", "u.gray2.inverse"]
    assert names[8:12] == ["u.phase0", "u.phase1", "u.phase2", "u.phase3"] and names[-1] == "v.phase3"
    assert np.array_equal(L, vitrail.calibration_patterns(LIGHT))
    assert np.all(L[0] == 1) and np.all(L[1] == 0) and L.min() >= 0 and L.max() <= 1
    idx = {n: i for i, n in enumerate(names)}
    for axis, coord, length in (("u", np.arange(32), 32), ("v", np.arange(24), 24)):
        bits = []
        for b in (2, 1, 0):
            f, inv = L[idx[f"{axis}.gray{b}"], ..., 0], L[idx[f"{axis}.gray{b}.inverse"], ..., 0]
            assert set(np.unique(f)) <= {0.0, 1.0} and np.all(f + inv == 1)
            prof = f[0] if axis == "u" else f[:, 0]
            assert np.all((f == prof[None]) if axis == "u" else (f == prof[:, None]))  # varies along its axis only
            bits.append(prof)
        assert np.array_equal(gray_decode(bits), (2 * coord) // 8)  # half-period index, coarse to fine
        for k in range(4):
            prof = L[idx[f"{axis}.phase{k}"], 0, :, 0] if axis == "u" else L[idx[f"{axis}.phase{k}"], :, 0, 0]
            np.testing.assert_allclose(prof, 0.5 + 0.5 * np.cos(2 * np.pi * (coord + 0.5) / 8 - np.pi / 2 * k), atol=1e-6)


@pytest.mark.parametrize("light, periods, q", [((16, 16), (8, 8), 18), ((6, 3), (4, 2), 18),
                                               ((1920, 1080), (8, 8), 46), ((37, 19), (8, 8), 2 + (2 * 4 + 4) + (2 * 3 + 4))])
def test_default_periods_cover_the_axis(light, periods, q):
    names = vitrail.calibration_frame_names(light)
    assert len(names) == q
    L = vitrail.calibration_patterns(light) if light[0] < 100 else None
    if L is not None:
        idx = {n: i for i, n in enumerate(names)}
        for a, axis in enumerate("uv"):
            nb = sum(1 for n in names if n.startswith(f"{axis}.gray") and not n.endswith("inverse"))
            bits = [L[idx[f"{axis}.gray{b}"], 0, :, 0] if a == 0 else L[idx[f"{axis}.gray{b}"], :, 0, 0]
                    for b in reversed(range(nb))]
            coord = np.arange(light[a])
            # Every half period of the axis, a partial last one included, has its own code.
            assert np.array_equal(gray_decode(bits), (2 * coord) // periods[a])


def test_pattern_arguments_refused():
    with pytest.raises(ValueError, match="power of two"):
        vitrail.calibration_patterns(LIGHT, period=6)
    with pytest.raises(ValueError, match="exceeds"):
        vitrail.calibration_patterns(LIGHT, period=(8, 32))
    with pytest.raises(ValueError, match="steps"):
        vitrail.calibration_patterns(LIGHT, steps=3)


# -- decoding and fitting ------------------------------------------------------------------


def test_decoded_positions_are_sub_pixel(capture, calibrated):
    _, _, truth, lead = capture
    err = np.linalg.norm(calibrated.measured - truth, axis=-1)
    near = inner(truth, 1.5)
    assert np.isfinite(err[near]).all()  # every lit pixel decodes, lead lines included
    assert np.median(err[near]) < 0.03 and np.percentile(err[near], 95) < 0.25
    far = inner(truth, 3.0)  # where the blur kernel is not cut by the plane's edge
    clear, dark = far & ~lead, far & lead  # lead lines pass 8 % of the light: noisier
    assert np.percentile(err[clear], 95) < 0.1 and err[clear].max() < 0.3
    assert np.percentile(err[dark], 95) < 0.4
    c = calibrated.confidence
    assert c.min() >= 0 and c.max() <= 1 and np.all(c[OPAQUE] == 0)


def test_homography_recovered(capture, calibrated):
    _, _, truth, _ = capture
    assert calibrated.model == "homography" and calibrated.distortion is None
    H = calibrated.homography
    assert H.shape == (3, 3) and H.dtype == np.float64
    pts = centres().reshape(-1, 1, 2)
    oracle = cv2.perspectiveTransform(pts, H).reshape(truth.shape)
    near = inner(truth, 0.0)
    err = np.linalg.norm(oracle - truth, axis=-1)[near]
    assert np.median(err) < 0.01 and err.max() < 0.03
    # The map is that homography where it is not flagged.
    ok = ~calibrated.flagged
    np.testing.assert_allclose(calibrated.map[ok], oracle[ok], atol=1e-3)
    truth_h = cv2.perspectiveTransform(pts, true_homography()).reshape(truth.shape)
    np.testing.assert_allclose(truth_h, truth, atol=1e-9)  # the oracle reads the truth's convention


def test_flagged_pixels_are_those_off_the_plane(capture, calibrated):
    _, _, truth, _ = capture
    flagged = calibrated.flagged
    assert np.all(flagged[~on_plane(truth, -1.0)])  # off the plane beyond a 1-pixel border
    assert not np.any(flagged[inner(truth, 1.0)])  # on it, dark lead lines included
    assert np.all(flagged[OPAQUE])
    assert np.array_equal(np.isnan(calibrated.map).any(axis=-1), flagged)
    assert 0.3 < flagged.mean() < 0.7


@pytest.mark.parametrize("kappa", [0.0, 0.12])
def test_distortion_chosen_only_when_present(kappa):
    rng = np.random.default_rng(7)
    L = vitrail.calibration_patterns(LIGHT)
    Y, truth, _ = simulate(L, rng, kappa=kappa)
    cal = vitrail.calibrate(Y, L)
    near = inner(truth, 1.0)
    err = np.linalg.norm(cal.map - truth, axis=-1)[near]
    assert np.isfinite(err).all()
    if kappa == 0:
        assert cal.model == "homography"
        assert np.percentile(err, 95) < 0.02
    else:
        assert cal.model == "distortion" and cal.distortion["k1"] < -0.05  # barrel
        assert np.percentile(err, 95) < 0.03
        forced = vitrail.calibrate(Y, L, model="homography")
        err_h = np.linalg.norm(forced.map - truth, axis=-1)[near & np.isfinite(forced.map[..., 0])]
        assert np.percentile(err_h, 95) > 3 * np.percentile(err, 95)
        assert forced.report()["median_residual"] > cal.report()["median_residual"]


def test_measured_model_is_the_decoded_map(capture):
    L, Y, _, _ = capture
    cal = vitrail.calibrate(Y, L, model="measured")
    ok = ~cal.flagged
    assert cal.model == "measured" and cal.homography is None
    np.testing.assert_array_equal(cal.map[ok], cal.measured[ok])
    assert np.all(np.isfinite(cal.measured[ok]))


def test_grey_camera_other_period_and_row_blocks(capture, monkeypatch):
    import vitrail.calibration as vc

    rng = np.random.default_rng(3)
    L = vitrail.calibration_patterns(LIGHT, period=4)
    Y, truth, _ = simulate(L, rng)
    whole = vitrail.calibrate(Y.sum(axis=-1, keepdims=True), L)
    assert whole.report()["periods"] == {"u": 4, "v": 4}
    err = np.linalg.norm(whole.map - truth, axis=-1)[inner(truth, 0.0)]
    assert np.percentile(err, 95) < 0.03
    # Bounded memory: many small row blocks and a small check sample decode the same.
    monkeypatch.setattr(vc, "_BLOCK_ELEMENTS", 1000)
    seen = []
    blocks = vitrail.calibrate(Y.sum(axis=-1, keepdims=True), L, progress=seen.append)
    np.testing.assert_array_equal(blocks.measured, whole.measured)
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] == 1.0


def test_report_and_files(calibrated, tmp_path):
    rep = calibrated.report()
    assert rep["model"] == "homography" and rep["periods"] == {"u": 8, "v": 8}
    assert rep["frames"] == vitrail.calibration_frame_names(LIGHT)
    assert 0 < rep["median_residual"] < 0.05 and rep["p95_residual"] >= rep["median_residual"]
    assert 0.3 < rep["decoded_share"] < 0.7 and 0.3 < rep["flagged_share"] < 0.7
    paths = calibrated.save_report(tmp_path / "cal")
    data = json.loads(open(paths["json"]).read())
    assert data["model"] == "homography" and np.allclose(data["homography"], calibrated.homography)
    exr = vitrail.read_image(paths["exr"])
    assert exr.shape == (40, 48, 4)
    np.testing.assert_array_equal(exr[..., :2], calibrated.map)
    np.testing.assert_array_equal(exr[..., 2], calibrated.confidence)
    png = vitrail.read_image(paths["png"])
    assert png.shape == (40, 48, 3)
    ok = ~calibrated.flagged
    np.testing.assert_allclose(png[..., 0][ok], calibrated.map[..., 0][ok] / LIGHT[0], atol=1 / 255)
    if shutil.which("oiiotool"):
        out = subprocess.run(["oiiotool", "--info", paths["exr"]], capture_output=True, text=True)
        assert out.returncode == 0 and re.search(r"48 x +40, 4 channel", out.stdout)


def test_geometry_through_the_map(calibrated):
    g = calibrated.geometry()
    assert g.map_kind == "homography" and g.window == calibrated.window
    np.testing.assert_allclose(g.homography / g.homography[2, 2], calibrated.homography, rtol=1e-9)
    pos = g.light_positions()
    ok = ~calibrated.flagged
    np.testing.assert_allclose(pos[ok], calibrated.map[ok], atol=1e-4)
    x, y = 20, 15
    assert tuple(g.anchor(x, y)) == tuple(int(v) for v in np.floor(calibrated.map[y, x]))
    assert calibrated.geometry(window=5).window == 5


def test_dense_geometry(calibrated):
    g = calibrated.geometry(dense=True)
    assert g.map_kind == "dense"
    np.testing.assert_array_equal(g.camera_to_light, calibrated.map)
    # Flagged pixels see no light plane: their rows of T stay zero.
    np.testing.assert_array_equal(g.light_mask(), ~calibrated.flagged)
    assert g.blind_pixels == int(calibrated.flagged.sum())


# -- marked points -------------------------------------------------------------------------


def marked(n, rng):
    """n light points on the plane (4 near its corners) and the camera positions that see them."""
    lig = np.array([[2.5, 2.0], [29.0, 3.25], [30.0, 21.0], [3.0, 22.5]] +
                   rng.uniform(4, 20, size=(n - 4, 2)).tolist())
    cam = cv2.perspectiveTransform(lig.reshape(-1, 1, 2), np.linalg.inv(true_homography())).reshape(-1, 2)
    return cam, lig


def test_calibrate_from_points_is_exact():
    H = true_homography()
    rng = np.random.default_rng(5)
    for n in (4, 7):
        cam, lig = marked(n, rng)
        cal = vitrail.calibrate_from_points(cam, lig, camera_size=CAMERA, light_size=LIGHT)
        assert cal.model == "homography" and cal.rms < 1e-6
        np.testing.assert_allclose(cal.homography, H, rtol=1e-5, atol=1e-6)
        truth = cv2.perspectiveTransform(centres().reshape(-1, 1, 2), H).reshape(40, 48, 2)
        ok = ~cal.flagged
        np.testing.assert_allclose(cal.map[ok], truth[ok], atol=1e-4)
        assert np.array_equal(cal.flagged, ~on_plane(truth))


def test_calibrate_from_points_refuses_bad_points():
    cam, lig = marked(4, np.random.default_rng(0))
    kw = dict(camera_size=CAMERA, light_size=LIGHT)
    with pytest.raises(ValueError, match="at least 4"):
        vitrail.calibrate_from_points(cam[:3], lig[:3], **kw)
    line = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [9.0, 9.0], [20.0, 20.0]])
    with pytest.raises(ValueError, match="degenerate"):
        vitrail.calibrate_from_points(line, lig[[0, 1, 2, 3, 0]] + [[0, 0], [0, 0], [0, 0], [0, 0], [1, 1]], **kw)
    three = cam.copy()
    three[2] = (cam[0] + cam[1]) / 2  # three of four on a line
    with pytest.raises(ValueError, match="degenerate"):
        vitrail.calibrate_from_points(three, lig, **kw)
    with pytest.raises(ValueError, match=r"light points \[1\] leave"):
        vitrail.calibrate_from_points(cam, lig + [[0, 0], [40, 0], [0, 0], [0, 0]], **kw)
    with pytest.raises(ValueError, match="NaN"):
        vitrail.calibrate_from_points(cam, np.where(np.arange(8).reshape(4, 2) == 3, np.nan, lig), **kw)
    # A correspondence that crosses the horizon: the map folds over between the points.
    fold = lig.copy()
    fold[[2, 3]] = fold[[3, 2]]
    with pytest.raises(ValueError, match="folds over|degenerate"):
        vitrail.calibrate_from_points(cam, fold, **kw)


# -- bad input -----------------------------------------------------------------------------


def frames(Y, *names):
    idx = {n: i for i, n in enumerate(vitrail.calibration_frame_names(LIGHT))}
    return [idx[n] for n in names]


def test_wrong_shapes_refused(capture):
    L, Y, _, _ = capture
    with pytest.raises(ValueError, match=r"expected 22 frames \(white, black, u\.gray2.*got 21"):
        vitrail.calibrate(Y[:-1], L)
    with pytest.raises(ValueError, match=r"\(Q, H_c, W_c, C\)"):
        vitrail.calibrate(Y[..., 0], L)
    with pytest.raises(ValueError, match=r"patterns must be \(Q, H_l, W_l, 1\)"):
        vitrail.calibrate(Y, L[..., 0])
    with pytest.raises(ValueError, match="hold 21 frames"):
        vitrail.calibrate(Y[:-1], L[:-1])
    wrong = L.copy()
    wrong[frames(Y, "u.gray1")[0]] = 1 - wrong[frames(Y, "u.gray1")[0]]
    with pytest.raises(ValueError, match=r"frame 4 'u\.gray1' differs"):
        vitrail.calibrate(Y, wrong)


def test_non_finite_input_named(capture):
    L, Y, _, _ = capture
    bad = Y.copy()
    bad[frames(Y, "v.phase2")[0], 3, 4, 0] = np.nan
    bad[frames(Y, "black")[0], 0, 0, 2] = np.inf
    with pytest.raises(ValueError, match=r"NaN or inf in frames 'black' \(0\.1% of pixels\), 'v\.phase2'"):
        vitrail.calibrate(bad, L)


def test_saturated_frames_named(capture):
    L, Y, _, _ = capture
    level = float(np.percentile(Y[0], 60))
    with pytest.raises(ValueError, match=r"saturated at .*'white' \(\d+\.\d% of pixels\).*saturation=float\('inf'\)"):
        vitrail.calibrate(np.minimum(Y, level), L)  # detected: a plateau at the maximum
    with pytest.raises(ValueError, match=r"saturated at .*'white'"):
        vitrail.calibrate(Y, L, saturation=level)
    ok = vitrail.calibrate(Y, L, saturation=float(Y.max()) + 1)  # above every value: nothing saturated
    assert ok.model == "homography" and ok.details["saturated_share"] == 0


def test_a_few_clipped_pixels_are_flagged_not_refused(capture, calibrated):
    L, Y, truth, _ = capture
    level = float(np.percentile(Y[0], 97))  # a glint: the brightest 3 % of 'white' clip
    clipped = np.minimum(Y, level)
    cal = vitrail.calibrate(clipped, L, window=calibrated.window)
    hit = np.any(clipped >= level, axis=(0, 3))
    assert 0.01 <= cal.details["saturated_share"] <= 0.2  # noise lifts a few more over the level in other frames
    assert np.all(np.isnan(cal.measured[hit]))  # not decoded...
    ok = ~cal.flagged
    err = np.linalg.norm(cal.map[ok] - truth[ok], axis=-1)
    assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.02  # ...and the fitted map is as good


def test_too_dark_refused(capture, rng):
    L, Y, _, _ = capture
    dark = (Y * 1e-3 + 0.003 * rng.standard_normal(Y.shape)).astype(np.float32)
    with pytest.raises(ValueError, match="too dark: frames 'white' - 'black'"):
        vitrail.calibrate(dark, L)
    swapped = Y[frames(Y, "black", "white") + list(range(2, len(Y)))]
    with pytest.raises(ValueError, match="'white' is darker than 'black'.*swapped"):
        vitrail.calibrate(swapped, L)


def test_missing_inverse_named(capture):
    L, Y, _, _ = capture
    bad = Y.copy()
    bad[frames(Y, "v.gray0.inverse")] = Y[frames(Y, "v.gray0")]
    with pytest.raises(ValueError, match=r"'v\.gray0' \+ 'v\.gray0\.inverse' != 'white' \+ 'black' in \d+\.\d% of lit"):
        vitrail.calibrate(bad, L)


def test_gray_frames_out_of_order_named(capture):
    L, Y, _, _ = capture
    bad = Y.copy()
    a, b = frames(Y, "u.gray2", "u.gray1")
    bad[[a, b]] = Y[[b, a]]
    with pytest.raises(ValueError, match=r"'u\.gray2' \+ 'u\.gray2\.inverse'.*'u\.gray1' \+ 'u\.gray1\.inverse'"):
        vitrail.calibrate(bad, L)


def test_phase_frames_out_of_order_named(capture):
    L, Y, _, _ = capture
    bad = Y.copy()
    a, b = frames(Y, "v.phase1", "v.phase2")
    bad[[a, b]] = Y[[b, a]]
    with pytest.raises(ValueError, match=r"v phase frames 'v\.phase0'\.\.'v\.phase3'.*out of order"):
        vitrail.calibrate(bad, L)
    a, b = frames(Y, "u.phase0", "u.phase2")  # a reflection: still a sinusoid, the map folds
    bad = Y.copy()
    bad[[a, b]] = Y[[b, a]]
    with pytest.raises(ValueError, match=r"folds over .* at camera pixels x \d+-\d+, y \d+-\d+.*'u\.phase\*'"):
        vitrail.calibrate(bad, L)


def test_folded_view_refused_with_where(capture):
    L, Y, _, _ = capture
    mirrored = Y.copy()
    mirrored[:, :, 24:] = Y[:, :, 23::-1]  # the right half sees the left half mirrored
    with pytest.raises(ValueError, match=r"folds over .* at camera pixels x \d+-\d+, y \d+-\d+ \(\d+ pixels\)"):
        vitrail.calibrate(mirrored, L)


def test_map_leaving_the_plane_refused_with_where():
    L = vitrail.calibration_patterns(LIGHT)
    Y, _, _ = simulate(L, np.random.default_rng(9), kappa=0.4)  # strong barrel: no homography fits
    with pytest.raises(ValueError, match=r"homography map leaves the light plane .* at camera pixels x \d+-\d+, y \d+-\d+"):
        vitrail.calibrate(Y, L, model="homography")
    assert vitrail.calibrate(Y, L).model == "distortion"  # which the distortion model does


def test_import_needs_neither_opencv_nor_scipy():
    import sys

    code = "import sys, vitrail; print('cv2' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
