"""Homography and dense camera-to-light maps (BandGeometry(homography=, camera_to_light=)) through
every part: anchors against the numpy oracle, pixels that see no light plane, crops and tiles, the
LTM file, recovery (eq. 7 in one piece and tiled), relighting, LOD, the simulator, pickling and bad
input. The conventions are in docs/conventions.md ("Geometry"), the file layout in
docs/ltm_file_format.md."""
from __future__ import annotations

import pickle
import shutil
import subprocess

import numpy as np
import pytest

import oracles
import vitrail
import vitrail.simulate as sim

# A camera tilted against the light plane: perspective foreshortening, a little rotation.
H_TILT = np.array([[0.62, 0.05, 0.4], [0.03, 0.58, -0.3], [0.012, -0.009, 1.0]])
# A horizon across the camera: rows with y + 1/2 < 2 look away from the plane (w' < 0).
H_HORIZON = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.25, -0.5]])


def barrel_map(camera, light, k=0.08, blind=()):
    """(H_c, W_c, 2) light positions of a scaled map with radial distortion; NaN at `blind` pixels."""
    wc, hc = camera
    wl, hl = light
    ys, xs = np.mgrid[0:hc, 0:wc] + 0.5
    nx, ny = xs / wc - 0.5, ys / hc - 0.5
    r2 = nx * nx + ny * ny
    u = (0.5 + nx * (1 + k * r2)) * wl
    v = (0.5 + ny * (1 + k * r2)) * hl
    m = np.stack([u, v], axis=-1).astype(np.float32)
    for x, y in blind:
        m[y, x] = np.nan
    return m


def maps():
    """(id, kwargs) of the non-affine geometries the tests sweep over."""
    cam, light = (12, 10), (8, 7)
    return [
        ("homography", dict(camera_size=cam, light_size=light, window=3, homography=H_TILT)),
        ("homography-horizon", dict(camera_size=(9, 8), light_size=(6, 6), window=3, homography=H_HORIZON)),
        ("dense", dict(camera_size=cam, light_size=light, window=3, camera_to_light=barrel_map(cam, light))),
        ("dense-blind", dict(camera_size=cam, light_size=light, window=5,
                             camera_to_light=barrel_map(cam, light, k=-0.1, blind=[(0, 0), (11, 9), (5, 4)]))),
    ]


MAPS = maps()


@pytest.fixture(params=[kw for _, kw in MAPS], ids=[i for i, _ in MAPS])
def g(request):
    return vitrail.BandGeometry(**request.param)


def library_anchors(g):
    wc, hc = g.camera_size
    a = np.array([[g.anchor(x, y) for x in range(wc)] for y in range(hc)], np.int64)
    return a[..., 0], a[..., 1]


def test_anchors_and_positions_follow_the_map(g):
    ax, ay = library_anchors(g)
    ox, oy = oracles.anchors(g)
    np.testing.assert_array_equal(ax, ox)
    np.testing.assert_array_equal(ay, oy)
    u, v = oracles.light_positions(g)
    pos = g.light_positions()
    assert pos.shape == (*g.camera_size[::-1], 2)
    np.testing.assert_allclose(pos[..., 0], u, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(pos[..., 1], v, rtol=1e-6, atol=1e-6)
    blind = np.isnan(u)
    np.testing.assert_array_equal(g.light_mask(), ~blind)
    assert g.blind_pixels == int(blind.sum())
    for y, x in zip(*np.nonzero(blind)):
        assert not g.sees_light(int(x), int(y))
        assert not any(g.cell_inside(int(x), int(y), i, j) for i in range(g.window) for j in range(g.window))


def test_kinds_and_what_they_report():
    hom = vitrail.BandGeometry(**MAPS[0][1])
    assert hom.map_kind == "homography" and hom.affine is None and hom.camera_to_light is None
    # Homogeneous: -H is the same map (the sign is fixed so that the camera's centre sees the
    # plane), 2H maps every pixel to the same place.
    np.testing.assert_array_equal(hom.homography, H_TILT)
    assert vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3, homography=-H_TILT) == hom
    other = vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3, homography=2 * H_TILT)
    np.testing.assert_array_equal(library_anchors(other)[0], library_anchors(hom)[0])
    np.testing.assert_array_equal(library_anchors(other)[1], library_anchors(hom)[1])
    with pytest.raises(ValueError, match="affine"):
        _ = hom.mapping
    dense = vitrail.BandGeometry(**MAPS[2][1])
    assert dense.map_kind == "dense" and dense.homography is None
    np.testing.assert_array_equal(dense.camera_to_light, MAPS[2][1]["camera_to_light"])
    assert dense != vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3,
                                         camera_to_light=barrel_map((12, 10), (8, 7), k=0.09))
    info = repr(hom)
    assert "homography" in info
    horizon = vitrail.BandGeometry(**MAPS[1][1])
    assert horizon.blind_pixels == 9 * 2  # rows 0 and 1
    assert not horizon.light_mask()[:2].any() and horizon.light_mask()[2:].all()
    # An affine homography is the affine map exactly.
    a = (0.5, 0.25, 0.125, -0.125, 0.75, 0.5)
    ha = np.array([[a[0], a[1], a[2]], [a[3], a[4], a[5]], [0, 0, 1]])
    ga = vitrail.BandGeometry(camera_size=(10, 8), light_size=(7, 6), window=3, affine=a)
    gh = vitrail.BandGeometry(camera_size=(10, 8), light_size=(7, 6), window=3, homography=ha)
    np.testing.assert_array_equal(library_anchors(ga)[0], library_anchors(gh)[0])
    np.testing.assert_array_equal(library_anchors(ga)[1], library_anchors(gh)[1])


def test_pickle_keeps_every_kind(g):
    back = pickle.loads(pickle.dumps(g))
    assert back == g and back.map_kind == g.map_kind
    np.testing.assert_array_equal(library_anchors(back)[0], library_anchors(g)[0])
    crop = g.cropped(2, 1, (5, 4), 1, 1, (6, 5))
    back = pickle.loads(pickle.dumps(crop))
    assert back == crop and back.camera_offset == crop.camera_offset and back.light_offset == crop.light_offset


@pytest.mark.parametrize("x0,y0,cw,ch,lx0,ly0", [(0, 0, 5, 4, 0, 0), (3, 2, 6, 5, 1, 2), (7, 6, 2, 2, 4, 3)])
def test_crops_keep_the_parent_anchors_exactly(g, x0, y0, cw, ch, lx0, ly0):
    wl, hl = g.light_size
    wc, hc = g.camera_size
    cw, ch = min(cw, wc - x0), min(ch, hc - y0)
    crop = g.cropped(x0, y0, (cw, ch), lx0, ly0, (wl - lx0, hl - ly0))
    assert crop.map_kind == g.map_kind and crop.camera_size == (cw, ch)
    ax, ay = library_anchors(g)
    cx, cy = library_anchors(crop)
    sub = (slice(y0, y0 + ch), slice(x0, x0 + cw))
    blind = ax[sub] == oracles.BLIND
    np.testing.assert_array_equal(cx, np.where(blind, oracles.BLIND, ax[sub] - lx0))
    np.testing.assert_array_equal(cy, np.where(blind, oracles.BLIND, ay[sub] - ly0))
    # ...and the oracle, reading the crop's offsets, agrees.
    np.testing.assert_array_equal(oracles.anchors(crop)[0], cx)


def test_relight_matches_the_sparse_oracle_and_blind_rows_are_zero(g, make_ltm, rng):
    for coupled in (False, True):
        ltm, band = make_ltm(g, 3, rng, coupled=coupled)
        light = rng.random((*g.light_size[::-1], 3)).astype(np.float32)
        got = ltm.relight(light)
        np.testing.assert_allclose(got, oracles.relight_oracle(ltm, light), rtol=1e-5, atol=1e-5)
        assert np.all(got[~g.light_mask()] == 0)
        prepared = vitrail.PreparedRelighter(ltm, path="band", precision="float32")
        np.testing.assert_allclose(prepared.relight(light), got, rtol=1e-5, atol=1e-5)


def test_banded_and_coded_files_round_trip_exactly(tmp_path, g, make_ltm, rng):
    ltm, band = make_ltm(g, 3, rng)
    ltm.set_metadata("method", "eq7")
    ltm.save(tmp_path / "band.exr")
    back = vitrail.load(tmp_path / "band.exr")
    assert back.geometry == g and back.geometry.map_kind == g.map_kind
    assert np.array_equal(back.band().view(np.uint32), band.view(np.uint32))
    np.testing.assert_array_equal(library_anchors(back.geometry)[0], library_anchors(g)[0])
    info = vitrail.inspect(tmp_path / "band.exr")
    assert info["map"] == g.map_kind and info["blind_pixels"] == g.blind_pixels
    assert len(info["parts"]) == (2 if g.map_kind == "dense" else 1)

    D = vitrail.learn_dictionary(ltm, atoms=6, shift=0, epochs=1, seed=0)
    coded = vitrail.fit_coded(ltm, D, max_nonzeros=3)
    coded.save(tmp_path / "coded.exr")
    cback = vitrail.load(tmp_path / "coded.exr")
    assert cback.geometry == g
    assert len(vitrail.inspect(tmp_path / "coded.exr")["parts"]) == (3 if g.map_kind == "dense" else 2)
    light = rng.random((*g.light_size[::-1], 3)).astype(np.float32)
    np.testing.assert_array_equal(cback.relight(light), coded.relight(light))


@pytest.mark.parametrize("x0,y0,w,h", [(0, 0, 4, 3), (5, 4, 4, 5), (2, 7, 7, 1)])
def test_region_reads_keep_the_map(tmp_path, g, make_ltm, rng, x0, y0, w, h):
    ltm, band = make_ltm(g, 1, rng)
    ltm.save(tmp_path / "t.exr")
    wc, hc = g.camera_size
    w, h = min(w, wc - x0), min(h, hc - y0)
    region = vitrail.load_region(tmp_path / "t.exr", x0, y0, w, h)
    assert region.geometry.map_kind == g.map_kind
    np.testing.assert_array_equal(region.band(), band[y0:y0 + h, x0:x0 + w])
    light = rng.random((*g.light_size[::-1], 1)).astype(np.float32)
    np.testing.assert_allclose(region.relight(light), ltm.relight(light)[y0:y0 + h, x0:x0 + w], atol=1e-6)


@pytest.mark.skipif(shutil.which("exrheader") is None, reason="exrheader (openexr) not installed")
def test_exr_tools_read_the_map(tmp_path, make_ltm, rng):
    hom = vitrail.BandGeometry(**MAPS[0][1])
    make_ltm(hom, 1, rng)[0].save(tmp_path / "h.exr")
    out = subprocess.run(["exrheader", str(tmp_path / "h.exr")], capture_output=True, text=True, check=True).stdout
    assert "vitrail:cameraToLight (type m33d)" in out
    dense = vitrail.BandGeometry(**MAPS[3][1])
    make_ltm(dense, 1, rng)[0].save(tmp_path / "d.exr")
    out = subprocess.run(["exrheader", str(tmp_path / "d.exr")], capture_output=True, text=True, check=True).stdout
    assert 'name (type string): "cameraToLight"' in out
    assert 'vitrail:cameraToLight (type string): "cameraToLight"' in out
    if shutil.which("oiiotool"):
        # The map part reads as a plain 2-channel float image: u, v of every camera pixel.
        subprocess.run(["oiiotool", "-a", str(tmp_path / "d.exr"), "--subimage", "cameraToLight", "-o",
                        str(tmp_path / "map.exr")], check=True, capture_output=True)
        m = vitrail.read_image(str(tmp_path / "map.exr"))
        np.testing.assert_array_equal(m, dense.camera_to_light)


def acquisition(g, rng, P, channels=3):
    band = oracles.random_band(g, channels, rng, density=0.7)
    truth = vitrail.Ltm.from_band(band, g)
    wl, hl = g.light_size
    L = rng.standard_normal((P, hl, wl, channels)).astype(np.float32)
    T = oracles.sparse_T(truth)
    Y = np.stack([oracles.relight_oracle(truth, L[p], T) for p in range(P)]).astype(np.float32)
    return band, L, Y


def test_recovery_is_exact_through_the_map_and_tiles_agree(tmp_path, g, rng):
    band, L, Y = acquisition(g, rng, P=3 * g.nu)
    got = vitrail.recover_banded(Y, L, g)
    assert got.geometry == g
    rec = got.band()
    err = np.abs(rec.astype(np.float64) - band)
    assert err.max() <= 1e-4 * band.max(), err.max()
    assert np.all(rec[~g.light_mask()] == 0)
    stats = vitrail.recover_tiled(Y, L, g, str(tmp_path / "tiled.exr"), tile=4)
    tiled = vitrail.load(tmp_path / "tiled.exr")
    assert tiled.geometry == g
    np.testing.assert_allclose(tiled.band(), rec, rtol=1e-5, atol=1e-6)
    wc, hc = g.camera_size
    assert stats["tiles"] == -(-wc // 4) * -(-hc // 4)  # really tiled: 4x4 tiles over the camera


def test_sparse_recovery_and_tile_geometry(tmp_path, rng):
    g = vitrail.BandGeometry(**MAPS[0][1]).with_window(5)
    glass = sim.glass(g, channels=1, material="heterogeneous", seed=1)
    D = vitrail.learn_dictionary(glass.ltm, atoms=12, shift=0, epochs=2, seed=0)
    L = sim.patterns("gaussian", 40, g.light_size, channels=1, seed=3)
    Y = sim.observe(glass.ltm, L, noise=None)
    one = vitrail.recover_sparse(Y, L, g, D, mu=1e-4)
    vitrail.recover_tiled(Y, L, g, str(tmp_path / "s.exr"), method="sparse", dictionary=D, mu=1e-4, tile=5)
    tiled = vitrail.load(tmp_path / "s.exr")
    light = np.random.default_rng(0).random((*g.light_size[::-1], 1)).astype(np.float32)
    np.testing.assert_allclose(tiled.relight(light), one.relight(light), rtol=1e-3, atol=1e-5)
    # Tiles of a homography geometry are crops of it.
    t = vitrail.tile_geometry(g, 5, 5, 5, 5, 0)
    tg = t["geometry"]
    assert tg.map_kind == "homography" and tg.camera_size == (5, 5)
    lx, ly = t["light"][:2]
    ax, ay = library_anchors(g)
    tx, ty = library_anchors(tg)
    np.testing.assert_array_equal(tx, ax[5:10, 5:10] - lx)
    np.testing.assert_array_equal(ty, ay[5:10, 5:10] - ly)


def test_simulated_glass_sees_only_through_the_map(g):
    glass = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    band = glass.ltm.band()
    assert np.all(np.isfinite(band)) and np.all(band >= 0)
    assert np.all(band[~g.light_mask()] == 0)
    # Every pixel whose window touches the plane transmits something; the others nothing.
    touches = (oracles.window_light_index(g) >= 0).any(axis=(-1, -2))
    assert np.all(band[touches].sum(axis=(-1, -2)) > 0)
    assert np.all(band[~touches] == 0)
    light = np.ones((*g.light_size[::-1], 3), np.float32)
    np.testing.assert_allclose(glass.ltm.relight(light), oracles.relight_oracle(glass.ltm, light), rtol=1e-5, atol=1e-6)


def test_coarsening_pools_the_map(g, make_ltm, rng):
    ltm, _ = make_ltm(g, 1, rng)
    c = vitrail.coarsen(ltm)
    gc = c.geometry
    assert gc.map_kind == g.map_kind
    wc, hc = g.camera_size
    assert gc.camera_size == ((wc + 1) // 2, (hc + 1) // 2)
    # A coarse pixel's light position, doubled, is the fine map at its block's centre (a
    # homography: exact, H' = diag(1/2, 1/2, 1) H diag(2, 2, 1)), or its block's mean (dense).
    fine = g.light_positions()
    coarse = gc.light_positions()
    H = None if g.homography is None else np.asarray(g.homography, np.float64)
    for y in range(hc // 2):
        for x in range(wc // 2):
            block = fine[2 * y:2 * y + 2, 2 * x:2 * x + 2].reshape(-1, 2)
            if H is not None:
                X, Y = 2 * x + 1.0, 2 * y + 1.0
                w = H[2, 0] * X + H[2, 1] * Y + H[2, 2]
                if w <= 0:
                    assert not gc.sees_light(x, y)
                    continue
                want = np.array([H[0, 0] * X + H[0, 1] * Y + H[0, 2], H[1, 0] * X + H[1, 1] * Y + H[1, 2]]) / w
                np.testing.assert_allclose(2 * coarse[y, x], want, rtol=1e-9, atol=1e-9)
            elif np.isfinite(block).all():
                np.testing.assert_allclose(coarse[y, x], block.mean(axis=0) / 2, rtol=1e-6, atol=1e-6)
    # Mass of every coarse row is the pooled mass of the fine rows it covers (none lost on-plane).
    fine_mass = ltm.band().sum(axis=(-1, -2))[..., 0]
    coarse_mass = c.band().sum(axis=(-1, -2))[..., 0]
    for y in range(hc // 2):
        for x in range(wc // 2):
            blk = fine_mass[2 * y:2 * y + 2, 2 * x:2 * x + 2]
            if gc.sees_light(x, y) and g.light_mask()[2 * y:2 * y + 2, 2 * x:2 * x + 2].all():
                assert coarse_mass[y, x] == pytest.approx(blk.mean(), rel=0.35)


@pytest.mark.parametrize("kwargs,match", [
    (dict(homography=np.eye(2)), "3x3"),
    (dict(homography=np.zeros((3, 3))), "singular|degenerate"),
    (dict(homography=np.array([[1, 0, 0], [0, 1, 0], [0, 0, np.nan]])), "finite|NaN"),
    (dict(camera_to_light=np.zeros((10, 12, 3), np.float32)), r"\(10, 12, 2\)"),
    (dict(camera_to_light=np.zeros((12, 10, 2), np.float32)), r"\(10, 12, 2\)"),
    (dict(homography=np.eye(3), camera_to_light=np.zeros((10, 12, 2), np.float32)), "at most one"),
    (dict(affine=(1, 0, 0, 0, 1, 0), homography=np.eye(3)), "at most one"),
])
def test_bad_maps_are_refused_naming_the_problem(kwargs, match):
    with pytest.raises(ValueError, match=match):
        vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3, **kwargs)


def test_half_blind_dense_entries_are_refused_naming_the_pixel():
    m = barrel_map((12, 10), (8, 7))
    m[3, 7, 1] = np.nan
    with pytest.raises(ValueError, match=r"\(7, 3\)"):
        vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3, camera_to_light=m)
    m = barrel_map((12, 10), (8, 7))
    m[2, 4, 0] = np.inf
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        vitrail.BandGeometry(camera_size=(12, 10), light_size=(8, 7), window=3, camera_to_light=m)


def test_tier_models_keep_the_map_and_are_chosen_by_measurement(tmp_path):
    """Tier fits (transmittance, shared PSF per sub-pixel phase) keep a homography; choose_tiers
    measures them on held-out light like any other, and a clear pane seen in perspective, whose
    centres fall anywhere in their light pixels, is not forced into one delta per row."""
    H = np.array([[0.45, 0.02, 1.0], [0.01, 0.42, 1.2], [0.002, 0.003, 1.0]])
    g = vitrail.BandGeometry(camera_size=(32, 32), light_size=(16, 16), window=5, homography=H)
    s = sim.glass(g, channels=1, material="clear", seed=2)
    for model in (vitrail.fit_transmittance(s.ltm), vitrail.fit_homogeneous(s.ltm)):
        assert model.geometry.map_kind == "homography"
        light = np.random.default_rng(1).random((16, 16, 1)).astype(np.float32)
        np.testing.assert_allclose(model.relight(light), oracles.relight_oracle(model, light), rtol=1e-5, atol=1e-6)
    held = sim.patterns("gaussian", 4, g.light_size, channels=1, seed=1)
    rep = vitrail.choose_tiers(s.ltm, held, min_snr_db=40, tile_size=16)
    snr = {c["label"]: c["snr_db"] for c in rep.candidates}
    assert snr["transmittance"] < 40 and "transmittance" not in rep.tiers()


def test_info_names_the_map(tmp_path, make_ltm, rng, capsys):
    from vitrail.cli import main

    g = vitrail.BandGeometry(**MAPS[3][1])
    make_ltm(g, 1, rng)[0].save(tmp_path / "d.exr")
    assert main(["info", str(tmp_path / "d.exr")]) == 0
    out = capsys.readouterr().out
    assert "map             dense (measured, part 'cameraToLight'); 3 camera pixel(s) see no light plane" in out
