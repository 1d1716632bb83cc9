"""Model tiers (tiers/tiers.h): the chooser picks the model each glass needs, on simulated slabs
made for each (clear, homogeneous, heterogeneous with bubbles), and every tier is an ordinary Ltm
the LTM file stores unchanged."""
from __future__ import annotations

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim

GEOMETRY = dict(camera_size=(64, 64), light_size=(32, 32), window=9)
TOLERANCE_DB = 20.0  # relit SNR of a tile against the reference under held-out Gaussian patterns


@pytest.fixture(scope="module")
def held_out():
    g = vitrail.BandGeometry(**GEOMETRY)
    # Held out: a seed the recoveries never use; Gaussian patterns excite every PSF detail.
    return sim.patterns("gaussian", 8, light_size=g.light_size, channels=1, seed=9001)


def slab(material, seed=1, channels=3):
    g = vitrail.BandGeometry(**GEOMETRY)
    return sim.glass(g, channels=channels, material=material, seed=seed, paint_fraction=0.0)


@pytest.fixture(scope="module")
def material_dictionary():
    # Learnt on other slabs of the same material (Sec. VII-A), as a digitisation would.
    train = [slab("heterogeneous", seed=s, channels=1).ltm for s in (11, 12, 13)]
    return vitrail.learn_dictionary(train, atoms=128, shift=0, epochs=10, max_training=50000, seed=1,
                                    epsilon=0.02, keep_border=True)


def test_clear_glass_gets_the_transmittance_model(held_out):
    s = slab("clear")
    rep = vitrail.choose_tiers(s.ltm, held_out, min_snr_db=TOLERANCE_DB, tile_size=16)
    assert set(rep.tiers()) == {"transmittance"}, rep.describe()
    assert rep.chosen_bytes * 20 < rep.reference_bytes  # joined: one term + row index a row, against 81 floats
    model = vitrail.build_candidate(s.ltm, "transmittance")
    assert model.geometry.window == 1  # delta PSFs on their anchors: banded w = 1 (nu = 1)
    light = np.random.default_rng(0).random((32, 32, 3)).astype(np.float32)
    np.testing.assert_allclose(model.relight(light), s.ltm.relight(light), atol=1e-6)


def test_homogeneous_glass_gets_the_shared_psf_model(held_out):
    s = slab("homogeneous")
    rep = vitrail.choose_tiers(s.ltm, held_out, min_snr_db=TOLERANCE_DB, tile_size=16)
    assert set(rep.tiers()) == {"homogeneous"}, rep.describe()
    snr = {c["label"]: c["snr_db"] for c in rep.candidates}
    assert snr["transmittance"] < TOLERANCE_DB and snr["banded w=3"] < TOLERANCE_DB
    model = vitrail.fit_homogeneous(s.ltm)
    codes = model.codes()
    # One PSF per sub-pixel phase (camera 2x finer: 4 phases), one term a row, unit-mass atoms.
    assert codes["atoms"].shape == (4, 9, 9)
    np.testing.assert_allclose(codes["atoms"].sum(axis=(1, 2)), 1.0, rtol=1e-5)
    assert np.all(np.diff(codes["row_start"]) <= 1)
    # The shared PSF is the simulator's: the model reproduces the truth to float precision.
    assert vitrail.snr(s.ltm, model) > 100


def test_heterogeneous_glass_with_bubbles_gets_the_coded_model(held_out, material_dictionary):
    s = slab("heterogeneous")
    assert np.any(s.labels == sim.BUBBLE)
    rep = vitrail.choose_tiers(s.ltm, held_out, min_snr_db=TOLERANCE_DB, tile_size=16,
                               dictionary=material_dictionary, epsilon=0.02, max_nonzeros=8)
    counts = rep.counts()
    assert counts["transmittance"] == 0 and counts["homogeneous"] == 0, rep.describe()
    assert counts["coded"] >= 0.75 * len(rep.tiers()), rep.describe()
    # Every choice is within tolerance and the cheapest such candidate on its tile.
    snr, nbytes, chosen = rep.tile_snr_db(), rep.tile_bytes(), rep.chosen()
    for ty in range(rep.tiles_y):
        for tx in range(rep.tiles_x):
            ok = snr[ty, tx] >= TOLERANCE_DB
            assert ok[chosen[ty, tx]]
            assert nbytes[ty, tx, chosen[ty, tx]] == nbytes[ty, tx][ok].min()
    assert rep.chosen_bytes == int(sum(nbytes[ty, tx, chosen[ty, tx]]
                                       for ty in range(rep.tiles_y) for tx in range(rep.tiles_x)))


def test_tier_models_survive_the_ltm_file(tmp_path, material_dictionary):
    s = slab("heterogeneous", seed=2)
    light = np.random.default_rng(1).random((32, 32, 3)).astype(np.float32)
    models = {
        "transmittance": vitrail.fit_transmittance(s.ltm),
        "homogeneous": vitrail.fit_homogeneous(s.ltm),
        "banded": vitrail.fit_banded(s.ltm, 5),
        "coded": vitrail.fit_coded(s.ltm, material_dictionary, epsilon=0.02, max_nonzeros=8),
    }
    assert models["transmittance"].kind == "coded"  # shifted PSF centres: a delta atom with shifts
    for name, m in models.items():
        path = tmp_path / f"{name}.exr"
        m.save(path)
        back = vitrail.load(path)
        assert back.kind == m.kind and back.geometry == m.geometry
        np.testing.assert_array_equal(back.relight(light), m.relight(light))
    # The banded tier keeps every row's mass (its transmittance).
    np.testing.assert_allclose(models["banded"].band().sum(axis=(3, 4)), s.ltm.band().sum(axis=(3, 4)), atol=1e-5)


def test_bad_arguments_are_named(held_out):
    s = slab("clear", channels=1)
    with pytest.raises(ValueError, match="32x32"):
        vitrail.choose_tiers(s.ltm, np.zeros((2, 16, 16, 1), np.float32))
    with pytest.raises(ValueError, match="band window 4"):
        vitrail.choose_tiers(s.ltm, held_out, band_windows=[4])
    with pytest.raises(ValueError, match="tile size"):
        vitrail.choose_tiers(s.ltm, held_out, tile_size=0)
    bad = held_out.copy()
    bad[1, 2, 3, 0] = np.nan
    with pytest.raises(ValueError, match="frame 1"):
        vitrail.choose_tiers(s.ltm, bad)
    with pytest.raises(ValueError, match="odd"):
        vitrail.fit_banded(s.ltm, 11)
    with pytest.raises(vitrail.Cancelled):
        vitrail.choose_tiers(s.ltm, held_out, progress=lambda f: False)


def test_homogeneous_psf_from_data_with_fewer_patterns_than_nu():
    import warnings

    g = vitrail.BandGeometry(camera_size=(48, 48), light_size=(24, 24), window=7)
    s = sim.glass(g, channels=3, material="homogeneous", seed=1, paint_fraction=0.0)
    L = sim.patterns("gaussian", 12, light_size=g.light_size, channels=1, seed=2)  # P = 12 < nu = 49
    Y = sim.observe(s.ltm, L, noise=0.01, seed=3)
    objectives = [vitrail.fit_homogeneous_from_data(Y, L, g, iterations=k).metadata["objective"] for k in (1, 2, 4)]
    # Alternating minimisation never increases the objective.
    assert objectives[0] >= objectives[1] >= objectives[2]
    model = vitrail.fit_homogeneous_from_data(Y, L, g, iterations=8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        eq7 = vitrail.recover_banded(Y, L, g)  # under-determined at P <= nu
    assert vitrail.snr(s.ltm, model) > 40 > vitrail.snr(s.ltm, eq7) + 20
    with pytest.raises(ValueError, match="12 observation"):
        vitrail.fit_homogeneous_from_data(Y, L[:5], g)


def test_assembled_tiers_relight_each_tile_as_its_model(tmp_path, held_out, material_dictionary):
    """A window of clear glass beside heterogeneous glass: the tiles' choices joined into one
    coded Ltm that relights every tile exactly as its chosen model, survives the file, and is
    smaller than the reference."""
    g = vitrail.BandGeometry(**GEOMETRY)
    clear, het = slab("clear").ltm, slab("heterogeneous", seed=3).ltm
    band = het.band().copy()
    band[:, :24] = clear.band()[:, :24]  # 1.5 tile columns: one tile column mixes both glasses
    ref = vitrail.Ltm.from_band(band, g)
    opts = dict(dictionary=material_dictionary, epsilon=0.02, max_nonzeros=8)
    rep = vitrail.choose_tiers(ref, held_out, min_snr_db=TOLERANCE_DB, tile_size=16, **opts)
    tiers = np.array(rep.tiers()).reshape(rep.tiles_y, rep.tiles_x)
    assert (tiers[:, 0] == "transmittance").all() and (tiers[:, 2:] != "transmittance").all(), rep.describe()
    mixed = vitrail.assemble_tiers(ref, rep, **opts)
    assert mixed.kind == "coded" and mixed.geometry == g
    assert mixed.metadata["tier_map"] == "".join(t[0] for t in rep.tiers())
    assert mixed.metadata["tier_tiles_transmittance"] == rep.counts()["transmittance"]
    assert mixed.nbytes < ref.nbytes

    light = np.random.default_rng(2).random((32, 32, 3)).astype(np.float32)
    out = mixed.relight(light)
    chosen = rep.chosen()
    for i, cand in enumerate(rep.candidates):
        mask = np.kron(chosen == i, np.ones((16, 16), bool))
        if not mask.any():
            continue
        model = vitrail.build_candidate(ref, cand["tier"], window=cand["window"], **opts)
        np.testing.assert_allclose(out[mask], model.relight(light)[mask], rtol=1e-5, atol=1e-7, err_msg=cand["label"])
    # Within the chooser's tolerance of the reference on every tile (held-out light).
    ref_out = ref.relight(light)
    for ty in range(rep.tiles_y):
        for tx in range(rep.tiles_x):
            a, b = out[16 * ty:16 * ty + 16, 16 * tx:16 * tx + 16], ref_out[16 * ty:16 * ty + 16, 16 * tx:16 * tx + 16]
            err = np.sum((a - b) ** 2)  # 0 where the chosen model is the reference itself
            assert err == 0 or 10 * np.log10(np.sum(b ** 2) / err) > TOLERANCE_DB - 3, (ty, tx, tiers[ty, tx])

    mixed.save(tmp_path / "mixed.exr")
    back = vitrail.load(tmp_path / "mixed.exr")
    assert back.metadata["tier_map"] == mixed.metadata["tier_map"]
    np.testing.assert_array_equal(back.relight(light), out)
    assert (tmp_path / "mixed.exr").stat().st_size < 0.5 * ref.nbytes


def test_assemble_tiers_refuses_another_ltms_report(held_out):
    s = slab("clear")
    rep = vitrail.choose_tiers(s.ltm, held_out, min_snr_db=TOLERANCE_DB, tile_size=16)
    other = vitrail.Ltm.from_band(np.zeros((32, 32, 3, 9, 9), np.float32),
                                  vitrail.BandGeometry(camera_size=(32, 32), light_size=(16, 16), window=9))
    with pytest.raises(ValueError, match="do not cover"):
        vitrail.assemble_tiers(other, rep)
