"""End to end on the Cycles glass rig (issue 16, item 3): show the calibration frames, random binary
training patterns and unseen lights; calibrate, recover T through the calibrated map with
``recover_banded`` and relight the unseen lights.

(a) ortho, the default BandGeometry map; (b) tilted 20 deg (plus yaw and a lens shift), through
``Calibration.geometry()``; beside it the rig's own map (the smooth-slab Snell trace: what a perfect
calibration gives) and the best affine map fitted to the calibrated one (affine-only recovery).

What the rig shows (measured, P = 400 binary patterns, 16x16 light, 32x32 camera, 32 samples):
the tilted transport has longer tails than the head-on one (light leaves the rough slab obliquely
after travelling inside it), so at equal windows (b) trails (a) by 4.5 dB (w = 9) to 14 dB
(w = 13) *whatever the map*: the rig's exact map gives the same figure as the calibrated one. Given
the window its transport needs (13 against (a)'s 9, each holding its transport to the same
share), (b) comes within 1 dB of (a). Over a 16x16 plane the perspective moves an affine window by
at most 1.3 light px, which these windows absorb, so affine-only recovery loses nothing here; where
the transport fills the window it does (tests/python/test_cli_calibrate.py: 155 dB against 23 dB).
"""
from __future__ import annotations

import numpy as np
import pytest

import glass_rig

vitrail = pytest.importorskip("vitrail")
pytest.importorskip("cv2")
pytest.importorskip("scipy")

import vitrail.simulate as sim  # noqa: E402

LIGHT = (16, 16)
CAMERA = (32, 32)
SAMPLES = 32
TILT = 20.0                     # degrees from the plane's normal (the issue asks >= 15)
WINDOW_ORTHO = 9                # holds 99.96 % of the head-on transport (mean over pixels)
WINDOW_TILTED = 13              # the tilted transport's tails need more (99.88 % inside 9x9)
P_TRAIN = 400                   # > 2 nu at w = 13
UNSEEN = 8

_captures = {}


def _unseen_lights():
    """Four smooth coloured gradients and four daytime skies (vitrail.simulate), (8, H_l, W_l, 3)."""
    W_l, H_l = LIGHT
    vs, us = np.mgrid[0:H_l, 0:W_l] + 0.5
    u, v = us / W_l, vs / H_l
    grads = []
    for k, (a, b, col) in enumerate([(1, 0, (1.0, 0.8, 0.6)), (0, 1, (0.5, 0.7, 1.0)),
                                     (0.7, -0.7, (0.9, 1.0, 0.7)), (-0.5, -0.9, (1.0, 0.6, 0.9))]):
        ramp = 0.15 + 0.85 * np.clip(0.5 + a * (u - 0.5) + b * (v - 0.5), 0, 1)
        wave = 0.1 * np.sin(2 * np.pi * (u * (k + 1) + v * (2 - k % 2)))
        grads.append(np.clip(ramp + wave, 0, None)[..., None] * np.array(col))
    skies, _info = sim.natural_illumination(LIGHT, frames=4, hdri="sunrise", hours=(9.0, 17.0), channels=3, seed=2)
    skies = skies / skies.reshape(4, -1).max(axis=1)[:, None, None, None]
    return np.concatenate([np.array(grads, np.float32), skies.astype(np.float32)])


def capture(view):
    """Renders (once per view) the calibration frames, the training patterns and the unseen lights."""
    if view not in _captures:
        rig = glass_rig.GlassRig(light_size=LIGHT, camera_size=CAMERA, view=view, samples=SAMPLES, tilt=TILT)
        cal_frames = vitrail.calibration_patterns(LIGHT)
        train = sim.patterns("bernoulli", P_TRAIN, LIGHT, channels=1, seed=11)
        unseen = _unseen_lights()
        Y_cal = rig.render(cal_frames)
        Y_train = rig.render(train)
        Y_unseen = rig.render(unseen)
        print(f"{view}: rendered {len(cal_frames)} calibration + {P_TRAIN} training + {len(unseen)} unseen frames, "
              f"{rig.seconds_per_frame():.3f} s a frame")
        _captures[view] = dict(rig_traced=rig.traced_map(), cal_frames=cal_frames, Y_cal=Y_cal, train=train,
                               Y_train=Y_train, unseen=unseen, Y_unseen=Y_unseen)
    return _captures[view]


def _psnr(relit, truth, mask):
    """PSNR (dB) over the camera pixels in ``mask``, peak the truth's maximum there."""
    d = (relit - truth)[mask]
    peak = truth[mask].max()
    return float(10 * np.log10(peak ** 2 / np.mean(d ** 2)))


def _relit_psnr(relight, c, mask):
    return float(np.mean([_psnr(relight(l), y, mask) for l, y in zip(c["unseen"], c["Y_unseen"])]))


def _camera_centres():
    ys, xs = np.mgrid[0:CAMERA[1], 0:CAMERA[0]] + 0.5
    return np.stack([xs, ys], axis=-1)


def test_calibration_finds_the_rigs_map():
    """Calibrated maps against the rig's own geometry: the default map head-on, the smooth-slab
    trace (Snell) tilted. Fails if calibration regresses."""
    W_l, H_l = LIGHT
    centres = _camera_centres()
    truth = {"ortho": np.stack([centres[..., 0] * W_l / CAMERA[0], centres[..., 1] * H_l / CAMERA[1]], axis=-1)}
    for view in ("ortho", "tilted"):
        c = capture(view)
        cal = vitrail.calibrate(c["Y_cal"], c["cal_frames"], window=WINDOW_TILTED if view == "tilted" else WINDOW_ORTHO)
        c["cal"] = cal
        want = truth.get(view, c["rig_traced"])
        ok = ~cal.flagged & (want > 1).all(axis=-1) & (want < np.array(LIGHT) - 1).all(axis=-1)
        err = np.hypot(*(cal.map - want)[ok].T)
        rep = cal.report()
        print(f"{view}: {cal!r}; |map - rig| median {np.median(err):.3f}, 95th pct {np.percentile(err, 95):.3f}, "
              f"max {err.max():.3f} light px over {ok.sum()} pixels; report median residual {rep['median_residual']}")
        assert ok.mean() > 0.3
        assert np.median(err) < 0.25 and np.percentile(err, 95) < 0.6


_results = {}


def _recover(c, geometry, mask):
    ltm = vitrail.recover_banded(c["Y_train"], c["train"], geometry)
    return _relit_psnr(ltm.relight, c, mask)


def results():
    """Relit PSNRs (mean over the unseen lights, dB), computed once."""
    if _results:
        return _results
    a = capture("ortho")
    b = capture("tilted")
    for c, w in ((a, WINDOW_ORTHO), (b, WINDOW_TILTED)):
        if "cal" not in c:
            c["cal"] = vitrail.calibrate(c["Y_cal"], c["cal_frames"], window=w)
    everywhere = np.ones(CAMERA[::-1], bool)
    g_a = vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=WINDOW_ORTHO)
    cal = b["cal"]
    seen = ~cal.flagged  # (b) is scored where the calibration says the camera sees the plane
    coef, res = glass_rig.fit_affine(_camera_centres()[seen], cal.map[seen])
    traced = np.where(seen[..., None], b["rig_traced"], np.nan).astype(np.float32)
    r = _results
    r["misfit"] = float(np.abs(res).max())
    for w in sorted({WINDOW_ORTHO, WINDOW_TILTED}):
        r["ortho", w] = _recover(a, g_a.with_window(w), everywhere)
        r["calibrated", w] = _recover(b, cal.geometry(w), seen)
        r["oracle", w] = _recover(b, vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=w,
                                                         camera_to_light=traced), seen)
        r["affine", w] = _recover(b, vitrail.BandGeometry(camera_size=CAMERA, light_size=LIGHT, window=w,
                                                         affine=coef), seen)
    lines = [f"relit PSNR (dB), mean over {UNSEEN} unseen lights, P = {P_TRAIN}, tilt {TILT:g} deg "
             f"({cal.model} map, best affine misfit up to {r['misfit']:.2f} light px):",
             "  window   (a) ortho   (b) calibrated   (b) rig's own map   (b) best affine"]
    for w in sorted({WINDOW_ORTHO, WINDOW_TILTED}):
        lines.append(f"  {w:6d}   {r['ortho', w]:9.2f}   {r['calibrated', w]:14.2f}   {r['oracle', w]:17.2f}   "
                     f"{r['affine', w]:15.2f}")
    lines.append(f"  target: (b) at w = {WINDOW_TILTED} {r['calibrated', WINDOW_TILTED]:.2f} against (a) at "
                 f"w = {WINDOW_ORTHO} {r['ortho', WINDOW_ORTHO]:.2f}")
    print("\n".join(lines))
    return r


def test_calibrated_map_recovers_as_the_rigs_own_map():
    """Calibration is as good as the truth: recovery through the calibrated homography equals
    recovery through the rig's traced map (Snell) to within 0.5 dB, at either window."""
    r = results()
    for w in (WINDOW_ORTHO, WINDOW_TILTED):
        assert r["calibrated", w] >= r["oracle", w] - 0.5, w


def test_relit_psnr_calibrated_tilted_within_1db_of_ortho():
    r = results()
    assert r["calibrated", WINDOW_TILTED] >= r["ortho", WINDOW_ORTHO] - 1.0


def test_affine_only_recovery_is_shown_beside_it():
    """At this plane size the affine window drifts by < 2 light px, which the windows absorb: the
    affine-only figure stays within 1 dB of the calibrated one (printed beside it). A calibration
    that regressed to worse than the best affine map fails here."""
    r = results()
    assert r["misfit"] > 0.5  # the perspective is really there
    for w in (WINDOW_ORTHO, WINDOW_TILTED):
        assert r["calibrated", w] >= r["affine", w] - 1.0, w
