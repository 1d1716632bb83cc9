"""The Cycles stained-glass rig (glass_rig.py): exactly linear renders in both views, the ortho
framing where the default BandGeometry map puts it, perspective in the tilted view, and how far one
light pixel spreads through the glass (which window recovery needs)."""
from __future__ import annotations

import numpy as np
import pytest

import glass_rig

LIGHT = (16, 16)
CAMERA = (32, 32)
SAMPLES = 32

_rig = {"key": None, "rig": None}
_basis = {}


def rig(view, **kw):
    """The rig for ``view``: building one resets Blender, so one lives at a time."""
    key = (view, tuple(sorted(kw.items())))
    if _rig["key"] != key:
        _rig["rig"] = glass_rig.GlassRig(light_size=LIGHT, camera_size=CAMERA, view=view, samples=SAMPLES, **kw)
        _rig["key"] = key
    return _rig["rig"]


def basis(view):
    if view not in _basis:
        r = rig(view)
        _basis[view] = r.render_basis()
        print(f"{view}: render_basis {LIGHT[0] * LIGHT[1]} frames, {r.seconds_per_frame():.3f} s a frame")
    return _basis[view]


def _rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


@pytest.mark.parametrize("view", ["ortho", "tilted"])
def test_renders_are_exactly_linear(view):
    r = rig(view)
    rng = np.random.default_rng(7)
    W_l, H_l = LIGHT
    a = rng.random((H_l, W_l, 3)).astype(np.float32)
    b = (rng.random((H_l, W_l, 1)) > 0.5).astype(np.float32) * np.float32(0.7)
    frames = np.stack([a, np.broadcast_to(b, a.shape), a + b, 2 * a, np.zeros_like(a)])
    Y = r.render(frames)
    assert Y.shape == (5, CAMERA[1], CAMERA[0], 3) and Y.dtype == np.float32
    assert Y[0].max() > 0.1
    add, scale = _rel(Y[0] + Y[1], Y[2]), _rel(2 * Y[0], Y[3])
    print(f"{view}: additivity {add:.2e}, scaling {scale:.2e}, {r.seconds_per_frame():.3f} s a frame "
          f"({SAMPLES} samples, {CAMERA[0]}x{CAMERA[1]} camera)")
    assert add < 1e-5 and scale < 1e-5
    assert np.all(Y[4] == 0.0)
    # A grey frame (C = 1) is the same light as its RGB copy.
    np.testing.assert_array_equal(r.render(b[None])[0], Y[1])
    # The same frame twice: the same image (fixed seed, no adaptivity).
    np.testing.assert_array_equal(r.render(a[None])[0], Y[0])


def test_light_plane_values_and_orientation_pass_unchanged():
    """Without the glass, the ortho camera sees each light pixel as a 2 x 2 block of camera pixels
    with its value exactly: rows top-down, Non-Color, strength 1."""
    r = rig("ortho")
    rng = np.random.default_rng(3)
    frame = rng.random((LIGHT[1], LIGHT[0], 3)).astype(np.float32) * 4
    r.slab.hide_render = True
    try:
        y = r.render(frame[None])[0]
    finally:
        r.slab.hide_render = False
    s = CAMERA[0] // LIGHT[0]
    np.testing.assert_allclose(y, np.repeat(np.repeat(frame, s, axis=0), s, axis=1), rtol=1e-6, atol=0)


def test_ortho_single_light_pixel_lands_where_the_framing_says():
    r = rig("ortho")
    W_l, H_l = LIGHT
    spots = [(3, 4), (12, 3), (8, 8), (4, 12), (12, 12)]       # (u, v): column, row
    frames = np.zeros((len(spots), H_l, W_l, 1), np.float32)
    for q, (u, v) in enumerate(spots):
        frames[q, v, u] = 1.0
    Y = r.render(frames)
    for (u, v), y in zip(spots, Y):
        got = glass_rig.centroid(y)
        want = ((u + 0.5) * CAMERA[0] / W_l, (v + 0.5) * CAMERA[1] / H_l)   # inverse of the default map
        assert np.allclose(r.light_to_camera(u + 0.5, v + 0.5), want, atol=1e-6)
        print(f"ortho spot {(u, v)}: centroid {got[0]:.2f}, {got[1]:.2f}; framing {want}")
        assert np.hypot(got[0] - want[0], got[1] - want[1]) < 0.5, (u, v, got, want)
    # The analytic maps agree with the default BandGeometry map (the head-on slab moves nothing).
    ys, xs = np.mgrid[0:CAMERA[1], 0:CAMERA[0]] + 0.5
    default = np.stack([xs * W_l / CAMERA[0], ys * H_l / CAMERA[1]], axis=-1)
    np.testing.assert_allclose(r.pinhole_map(), default, atol=1e-4)
    np.testing.assert_allclose(r.traced_map(), default, atol=1e-4)


def test_tilted_view_is_a_perspective_through_refracting_glass():
    r = rig("tilted")
    cam = r.camera.data
    assert r.tilt_degrees >= 15.0 and cam.type == "PERSP"
    assert cam.shift_x != 0.0 and cam.shift_y != 0.0
    W_l, H_l = LIGHT
    corners = [(2, 2), (13, 2), (13, 13), (2, 13)]             # a square of light pixels
    frames = np.zeros((4, H_l, W_l, 1), np.float32)
    for q, (u, v) in enumerate(corners):
        frames[q, v - 1:v + 1, u - 1:u + 1] = 1.0                 # 2 x 2 spots centred on (u, v)
    Y = r.render(frames)
    got = np.array([glass_rig.centroid(y, threshold=0.02) for y in Y])
    _, res = glass_rig.fit_affine(np.array(corners, float), got)
    misfit = float(np.abs(res).max())
    print(f"tilted: corner images {np.round(got, 2).tolist()}; best affine misfit {misfit:.2f} camera px")
    assert misfit >= 0.5
    # The glass moves the image: where each camera pixel's transport row is centred (measured one
    # light pixel at a time) follows the smooth-slab trace (Snell at both faces), not the pinhole
    # projection without glass.
    measured = glass_rig.transport_centroids(basis("tilted"))
    traced, pinhole = r.traced_map(), r.pinhole_map()
    inner = (traced > 1.5).all(axis=-1) & (traced < np.array(LIGHT) - 1.5).all(axis=-1) & np.isfinite(measured).all(axis=-1)
    d_traced = np.hypot(*(measured - traced)[inner].T)
    d_pinhole = np.hypot(*(measured - pinhole)[inner].T)
    d_glass = np.hypot(*(traced - pinhole)[inner].T)
    print(f"tilted: measured map vs traced: median {np.median(d_traced):.2f}, 95th pct {np.percentile(d_traced, 95):.2f}; "
          f"vs pinhole: median {np.median(d_pinhole):.2f}; the slab moves the image {np.median(d_glass):.2f} light px "
          f"({inner.sum()} pixels)")
    assert np.median(d_glass) > 0.4
    assert np.median(d_traced) < 0.3
    assert np.median(d_pinhole) > np.median(d_traced) + 0.3
    cam_xy = (np.stack(np.mgrid[0:CAMERA[1], 0:CAMERA[0]][::-1], axis=-1) + 0.5).reshape(-1, 2)
    _, res = glass_rig.fit_homography(cam_xy, traced.reshape(-1, 2))
    print(f"tilted: traced map vs its best homography: max {np.abs(res).max():.3f} light px")


@pytest.mark.parametrize("view", ["ortho", "tilted"])
def test_how_far_a_light_pixel_spreads(view):
    """The measured transport, one light pixel at a time: the share of each camera pixel's light
    inside the w x w window about its traced anchor, and the camera footprint of one light pixel."""
    r = rig(view)
    T = basis(view)
    shares = glass_rig.window_energy(T, r.traced_map(), widths=(1, 3, 5, 7, 9))
    for w, s in shares.items():
        print(f"{view}: w = {w}: mean {s.mean():.4f}, 5th percentile {np.percentile(s, 5):.4f} (n = {len(s)})")
    assert shares[1].mean() < 0.8                 # the glass really blurs
    assert shares[5].mean() > 0.98 and shares[7].mean() > 0.99
    # One light pixel in the middle, seen in the camera.
    u, v = 8, 8
    psf = T[:, :, :, v, u].sum(axis=2)
    c = glass_rig.centroid(psf)
    r50, r90, r99 = (glass_rig.energy_radius(psf, c, f) for f in (0.5, 0.9, 0.99))
    print(f"{view}: light pixel {(u, v)} → camera radius holding 50 / 90 / 99 %: {r50:.2f} / {r90:.2f} / {r99:.2f} px")
    assert r90 > 1.0
