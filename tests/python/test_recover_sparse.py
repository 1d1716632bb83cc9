"""Sparse recovery in a learned dictionary, eqs. (10)-(12): coded LTMs whose codes respect the
constraints, that beat eq. (7) below nu, and that fail loudly on bad input."""
import warnings

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim


@pytest.fixture(scope="module")
def material():
    """A sample slab and a target slab of one material, and a dictionary learnt on the sample."""
    g = vitrail.BandGeometry(camera_size=(32, 32), light_size=(16, 16), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=64, shift=1, epsilon=0.02, seed=0, epochs=6)
    return g, target, D


def acquire(target, P, noise=0.01, seed=0):
    L = sim.patterns("gaussian", P, light_size=target.ltm.geometry.light_size, channels=1, seed=10 + seed)
    return sim.observe(target.ltm, L, noise=noise, seed=20 + seed), L


def test_below_nu_the_dictionary_beats_one_off_recovery(material):
    g, target, D = material
    Y, L = acquire(target, 25)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        e7 = vitrail.recover_banded(Y, L, g)
    e10 = vitrail.recover_sparse(Y, L, g, D, mu="auto")
    s7, s10 = vitrail.snr(target.ltm, e7), vitrail.snr(target.ltm, e10)
    assert e10.kind == "coded"
    assert s10 >= s7 + 10, (s7, s10)
    assert s10 >= 18, s10  # K = 64 on a 32x32 sample; the 22 dB figure is for K = 256
    assert e10.metadata["solver_failures"] == 0


def test_codes_are_non_negative_and_inside_the_l1_ball(material):
    g, target, D = material
    Y, L = acquire(target, 40, seed=1)
    mu = 0.3
    e = vitrail.recover_sparse(Y, L, g, D, mu=mu)
    codes = e.codes()
    assert (codes["weight"] > 0).all()
    masses = np.add.reduceat(codes["weight"], codes["row_start"][:-1].astype(np.int64)) if len(codes["weight"]) else []
    counts = np.diff(codes["row_start"].astype(np.int64))
    masses = np.where(counts > 0, masses, 0.0)
    assert masses.max() <= mu * (1 + 1e-5)
    # Unit-mass atoms: a row's decoded mass (on the plane) never exceeds its code's l1 norm.
    band = e.band().reshape(-1, 81).sum(axis=1)
    assert (band <= masses + 1e-5).all()


def test_coded_relighting_equals_decoded_relighting(material):
    g, target, D = material
    Y, L = acquire(target, 30, seed=2)
    e = vitrail.recover_sparse(Y, L, g, D, mu="auto", shift=1)
    assert e.geometry.window == 11
    light = np.random.default_rng(0).random((16, 16, 3)).astype(np.float32)
    np.testing.assert_allclose(e.relight(light), e.decode().relight(light), rtol=1e-5, atol=1e-6)


def test_shift_mode_auto_picks_by_determination(material):
    g, target, D = material
    Y, L = acquire(target, 20, seed=3)
    below = vitrail.recover_sparse(Y, L, g, D, shift=1)
    assert below.metadata["shift_mode"] == "centre"
    assert below.geometry.window == 11  # the requested shift still sizes the window
    codes = below.codes()
    assert (codes["dx"] == 0).all() and (codes["dy"] == 0).all()
    Y, L = acquire(target, 90, seed=3)
    assert vitrail.recover_sparse(Y[:, :8, :8], L, vitrail.BandGeometry(
        camera_size=(8, 8), light_size=(16, 16), window=9, affine=(0.5, 0, 0, 0, 0.5, 0)),
        D, shift=1).metadata["shift_mode"] == "joint"


def test_coupled_colour_gives_three_slots(material):
    g, target, D = material
    Y, L = acquire(target, 30, seed=4)
    L3 = np.repeat(L, 3, axis=3) * np.array([1.0, 0.8, 0.5], np.float32)
    Y3 = target.ltm.relight_stack(L3)
    e = vitrail.recover_sparse(Y3, L3, g, D, mu="auto", coupled=True)
    assert e.coupling == vitrail.Coupling.COUPLED
    assert e.band().shape == (32, 32, 3, 3, 9, 9)
    assert np.isfinite(e.band()).all() and (e.band() >= 0).all()
    assert e.metadata["method"] == "eq12-coupled"


def test_missing_frames_are_skipped_not_propagated(material):
    g, target, D = material
    Y, L = acquire(target, 30, seed=5)
    Y = Y.copy()
    Y[3, 5, 7, 1] = np.nan
    Y[8, 5, 7, 1] = np.inf
    e = vitrail.recover_sparse(Y, L, g, D)
    assert e.metadata["pixels_missing_frames"] == 1
    assert np.isfinite(e.band()).all()


def test_bad_arguments_name_the_problem(material):
    g, target, D = material
    Y, L = acquire(target, 10, seed=6)
    with pytest.raises(ValueError, match="window"):
        vitrail.recover_sparse(Y, L, g.with_window(7), D)
    with pytest.raises(ValueError, match="mu"):
        vitrail.recover_sparse(Y, L, g, D, mu="sometimes")
    with pytest.raises(ValueError, match="mu must be >= 0"):
        vitrail.recover_sparse(Y, L, g, D, mu=-1.0)
    with pytest.raises(ValueError, match="shift_mode"):
        vitrail.recover_sparse(Y, L, g, D, shift=1, shift_mode="sideways")
    with pytest.raises(ValueError, match="illumination"):
        vitrail.recover_sparse(Y, L[:5], g, D)
    with pytest.raises(ValueError, match="3 channels"):
        vitrail.recover_sparse(Y[..., :2], L, g, D, coupled=True)


def test_progress_and_cancel(material):
    g, target, D = material
    Y, L = acquire(target, 10, seed=7)
    seen = []
    vitrail.recover_sparse(Y, L, g, D, progress=lambda f: seen.append(f))
    assert seen and seen[-1] == 1.0 and all(a <= b for a, b in zip(seen, seen[1:]))
    with pytest.raises(vitrail.Cancelled):
        vitrail.recover_sparse(Y, L, g, D, progress=lambda f: False)


def test_joint_translations_beat_averaging_when_well_determined(material):
    """Eq. (11) both ways on the same well-determined data (P > support cells): the joint cone
    of translated atoms represents the glass better than the Appendix's average."""
    g, target, D = material
    small = vitrail.BandGeometry(camera_size=(12, 12), light_size=(16, 16), window=9,
                                 affine=(0.5, 0, 1.0, 0, 0.5, 1.0))  # the crop [2:14] of the 32x32 map
    sub = vitrail.Ltm.from_band(np.ascontiguousarray(target.ltm.band()[2:14, 2:14]), small)
    L = sim.patterns("gaussian", 100, light_size=(16, 16), channels=1, seed=30)
    Y = sim.observe(sub, L, noise=0.01, seed=31)
    # prune=False: this compares the solves; the compact codes' refit over the union of the
    # averaged translations is itself a joint fit (test_code_size.py covers pruning).
    joint = vitrail.recover_sparse(Y, L, small, D, mu="auto", shift=1, shift_mode="joint", prune=False)
    avg = vitrail.recover_sparse(Y, L, small, D, mu="auto", shift=1, shift_mode="average", prune=False)
    assert joint.metadata["shift_mode"] == "joint" and avg.metadata["shift_mode"] == "average"
    assert vitrail.snr(sub, joint) > vitrail.snr(sub, avg) + 3


def test_working_set_reaches_the_whole_dictionarys_optimum():
    """Column generation (the default past 384 atoms) against solves over all atoms: the same
    certified optimum under natural light (objectives equal to the tolerance), whatever mu, per
    channel (eq. 10) and coupled (eq. 12)."""
    g = vitrail.BandGeometry(camera_size=(24, 24), light_size=(8, 8), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=5)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=6)
    rows = sample.ltm.band().reshape(-1, 81).astype(np.float64)
    rows = rows[rows.sum(axis=1) > 0]
    rng = np.random.default_rng(0)
    atoms = rows[rng.choice(len(rows), 600, replace=False)] + 1e-3 * rng.random((600, 81))
    D = vitrail.Dictionary.from_atoms(atoms.reshape(600, 9, 9).astype(np.float32), "test")
    frames = sim.natural_illumination(g.light_size, frames=60, seed=3)
    L = np.asarray(frames[0] if isinstance(frames, tuple) else frames, np.float32)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    energy = float(np.sum(Y.astype(np.float64) ** 2))
    for mu, coupled in (("auto", False), ((1.1 * target.transmittance).astype(np.float32), False), ("auto", True)):
        fits = {}
        for ws in (True, False):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", vitrail.VitrailWarning)
                ltm = vitrail.recover_sparse(Y, L, g, D, mu, prune=False, working_set=ws, coupled=coupled, threads=2)
            assert ltm.metadata["solver_failures"] == 0
            assert ltm.metadata["max_kkt_violation"] <= 1e-8
            residual = Y.astype(np.float64) - ltm.relight_stack(L).astype(np.float64)
            fits[ws] = (float(np.sum(residual ** 2)), ltm)
        (f_ws, a), (f_all, b) = fits[True], fits[False]
        # Both certified to 1e-8 of the scale: the objectives agree far below the data's energy
        # (float32 code weights limit the comparison, not the solvers).
        assert abs(f_ws - f_all) <= 1e-5 * energy, (mu if isinstance(mu, str) else "map", coupled, f_ws, f_all)
        band_a, band_b = a.band().astype(np.float64), b.band().astype(np.float64)
        assert 10 * np.log10(np.sum(band_b ** 2) / np.sum((band_a - band_b) ** 2)) > 30
        if not coupled:
            # The sets restart per row of windows: the same bits on one thread as on two.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", vitrail.VitrailWarning)
                one = vitrail.recover_sparse(Y, L, g, D, mu, prune=False, working_set=True, threads=1)
            assert np.array_equal(one.band(), a.band())
