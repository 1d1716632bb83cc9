"""recover_sparse(ensemble=N): the mean of N recoveries from random frame subsets (bagging),
checked against the members recomputed through the public API, and its measured effect with few
controlled patterns (recovery/ensemble.h; docs/decisions.md, "Bagging eq. (10) over frame subsets")."""
from __future__ import annotations

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim


def snr(ref, x):
    return 10 * np.log10((ref ** 2).sum() / ((ref - x) ** 2).sum())


@pytest.fixture(scope="module")
def case():
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=5)
    sample = sim.glass(vitrail.BandGeometry(camera_size=(24, 24), light_size=(12, 12), window=5), channels=1,
                       material="heterogeneous", seed=1)
    target = sim.glass(g, channels=1, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=24, shift=0, epsilon=0.02, seed=0, epochs=3)
    L = sim.patterns("gaussian", 10, light_size=g.light_size, seed=3)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    return g, D, L, Y


def test_the_ensemble_is_the_mean_of_its_members(case):
    g, D, L, Y = case
    ens = vitrail.recover_sparse(Y, L, g, D, ensemble=3, ensemble_fraction=0.7, ensemble_seed=5,
                                 ensemble_calibrate_mass=False)
    md = ens.metadata
    assert "ensemble_mass_weight" not in md
    assert md["ensemble_members"] == 3 and md["ensemble_seed"] == 5 and md["patterns"] == 10
    subsets = [[int(i) for i in s.split(",")] for s in md["ensemble_subsets"].split(";")]
    assert len(subsets) == 3 and len({tuple(s) for s in subsets}) == 3
    members = []
    for s in subsets:
        assert len(s) == 7 and s == sorted(set(s)) and 0 <= s[0] and s[-1] < 10
        members.append(vitrail.recover_sparse(Y[s], L[s], g, D, ensemble=0))
    mean = np.mean([m.decode().band() for m in members], axis=0)
    np.testing.assert_allclose(ens.decode().band(), mean, rtol=1e-5, atol=1e-7 * float(mean.max()))
    assert md["solves"] == sum(m.metadata["solves"] for m in members)
    assert md["max_kkt_violation"] == max(m.metadata["max_kkt_violation"] for m in members)
    # The union of the members' terms: no (atom, shift) twice in a row.
    codes = ens.codes()
    starts = codes["row_start"].astype(np.int64)
    for r in range(0, len(starts) - 1, 17):
        keys = list(zip(codes["atom"][starts[r]:starts[r + 1]], codes["dx"][starts[r]:starts[r + 1]],
                        codes["dy"][starts[r]:starts[r + 1]]))
        assert len(keys) == len(set(keys))


def test_all_frames_in_every_member_is_one_recovery(case):
    g, D, L, Y = case
    one = vitrail.recover_sparse(Y, L, g, D)
    two = vitrail.recover_sparse(Y, L, g, D, ensemble=2, ensemble_fraction=1.0)
    np.testing.assert_allclose(two.decode().band(), one.decode().band(), rtol=1e-6, atol=1e-9)
    assert two.metadata["solves"] == 2 * one.metadata["solves"]


def test_the_seed_decides_the_subsets(case):
    g, D, L, Y = case
    a = vitrail.recover_sparse(Y, L, g, D, ensemble=2, ensemble_seed=1)
    b = vitrail.recover_sparse(Y, L, g, D, ensemble=2, ensemble_seed=1)
    c = vitrail.recover_sparse(Y, L, g, D, ensemble=2, ensemble_seed=2)
    assert a.metadata["ensemble_subsets"] == b.metadata["ensemble_subsets"] != c.metadata["ensemble_subsets"]
    np.testing.assert_array_equal(a.codes()["weight"], b.codes()["weight"])


def test_auto_averages_16_members_below_a_third_of_the_window_only(case):
    """ensemble="auto" (the default): with 3 P < window² the same LTM as ensemble=16, else one recovery."""
    g, D, L, Y = case  # P = 10, window 5: 30 >= 25, one recovery
    one, auto = vitrail.recover_sparse(Y, L, g, D, ensemble=0), vitrail.recover_sparse(Y, L, g, D)
    assert "ensemble_members" not in auto.metadata and "ensemble_rule" not in auto.metadata
    for key in ("row_start", "atom", "weight"):
        assert np.array_equal(auto.codes()[key], one.codes()[key]), key
    few_Y, few_L = Y[:8], L[:8]  # 24 < 25: 16 members
    auto = vitrail.recover_sparse(few_Y, few_L, g, D)
    ens = vitrail.recover_sparse(few_Y, few_L, g, D, ensemble=16)
    assert auto.metadata["ensemble_members"] == 16 and auto.metadata["ensemble_rule"].startswith("auto")
    assert auto.metadata["ensemble_subsets"] == ens.metadata["ensemble_subsets"]
    assert np.array_equal(auto.decode().band(), ens.decode().band())


def test_bad_ensemble_arguments_are_named(case):
    g, D, L, Y = case
    with pytest.raises(ValueError, match="ensemble must be >= 0"):
        vitrail.recover_sparse(Y, L, g, D, ensemble=-1)
    for bad in ("many", True, 2.5):
        with pytest.raises(ValueError, match="ensemble must be 'auto' or a member count"):
            vitrail.recover_sparse(Y, L, g, D, ensemble=bad)
    for f in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="ensemble_fraction must be in"):
            vitrail.recover_sparse(Y, L, g, D, ensemble=2, ensemble_fraction=f)


def test_progress_runs_once_over_all_members_and_cancels(case):
    g, D, L, Y = case
    seen = []
    vitrail.recover_sparse(Y, L, g, D, ensemble=3, progress=lambda f: seen.append(f) or True)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0) and seen[0] < 1 / 3
    with pytest.raises(vitrail.Cancelled):
        vitrail.recover_sparse(Y, L, g, D, ensemble=3, progress=lambda f: f < 0.5)


def test_few_patterns_gain_on_average_over_four_windows():
    """12 Gaussian patterns of 81 cells, four held-out windows and dictionaries: the measured
    regime where bagging helps (+1.6 dB mean SNR of T when this test was written, worst +0.0),
    and where the default (ensemble="auto") turns it on."""
    g = vitrail.BandGeometry(camera_size=(32, 32), light_size=(32, 32), window=9)
    gains = []
    for seed in range(4):
        sample = sim.glass(vitrail.BandGeometry(camera_size=(48, 48), light_size=(48, 48), window=9), channels=1,
                           material="heterogeneous", seed=10 + seed)
        target = sim.glass(g, channels=1, material="heterogeneous", seed=20 + seed)
        D = vitrail.learn_dictionary(sample.ltm, atoms=64, shift=1, epsilon=0.02, seed=seed, epochs=4)
        L = sim.patterns("gaussian", 12, light_size=g.light_size, seed=30 + seed)
        Y = sim.observe(target.ltm, L, noise=0.01, seed=40 + seed)
        T = target.ltm.band()
        one = snr(T, vitrail.recover_sparse(Y, L, g, D, ensemble=0).decode().band())
        auto = vitrail.recover_sparse(Y, L, g, D)  # 3 P < 81: the default averages 16 members
        assert auto.metadata["ensemble_members"] == 16 and auto.metadata["ensemble_rule"].startswith("auto")
        gains.append(snr(T, auto.decode().band()) - one)
    assert np.mean(gains) >= 1.0 and min(gains) >= -0.5, gains


@pytest.mark.parametrize("opts", [dict(coupled=True), dict(shift=1, shift_mode="average"),
                                  dict(shift=1, shift_mode="joint")])
def test_every_mode_averages_its_members(opts):
    """Eq. (12)'s three slots and eq. (11)'s translated terms merge by (atom, shift) like eq. (10)'s."""
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=5)
    sample = sim.glass(vitrail.BandGeometry(camera_size=(24, 24), light_size=(12, 12), window=5), channels=3,
                       material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=24, shift=1, epsilon=0.02, seed=0, epochs=3)
    L = sim.patterns("gaussian", 30, light_size=g.light_size, channels=3, seed=3, independent_channels=True)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    ens = vitrail.recover_sparse(Y, L, g, D, ensemble=3, ensemble_calibrate_mass=False, **opts)
    assert ens.geometry.window == (7 if opts.get("shift") else 5)
    subsets = [[int(i) for i in s.split(",")] for s in ens.metadata["ensemble_subsets"].split(";")]
    mean = np.mean([vitrail.recover_sparse(Y[s], L[s], g, D, ensemble=0, **opts).decode().band() for s in subsets], axis=0)
    np.testing.assert_allclose(ens.decode().band(), mean, rtol=1e-5, atol=1e-6 * float(mean.max()))


def test_mass_calibration_is_the_held_out_stacking_of_the_mean_and_eq7(case):
    """Recomputed through the public API: w from the members' held-out frames (the mix's least
    squares, clipped to [0, 1]), then every pixel-channel of the plain mean scaled so that its
    floodlight response is w x its own + (1 - w) x eq. (7)'s on all frames."""
    g, D, L, Y = case
    L, Y = np.ascontiguousarray(L[:8]), np.ascontiguousarray(Y[:8])  # 3 P < 25 cells: the calibrated regime
    kw = dict(ensemble=3, ensemble_fraction=0.7, ensemble_seed=5)
    plain = vitrail.recover_sparse(Y, L, g, D, ensemble_calibrate_mass=False, **kw)
    cal = vitrail.recover_sparse(Y, L, g, D, **kw)
    md = cal.metadata
    subsets = [[int(i) for i in s.split(",")] for s in md["ensemble_subsets"].split(";")]
    num = den = 0.0
    for s in subsets:
        sparse_m = vitrail.recover_sparse(Y[s], L[s], g, D, ensemble=0)
        banded_m = vitrail.recover_banded(Y[s], L[s], g)
        for p in sorted(set(range(len(L))) - set(s)):
            re = (Y[p] - sparse_m.relight(L[p])).astype(np.float64).ravel()
            r7 = (Y[p] - banded_m.relight(L[p])).astype(np.float64).ravel()
            num -= r7 @ (re - r7)
            den += (re - r7) @ (re - r7)
    w = float(np.clip(num / den, 0, 1))
    assert md["ensemble_mass_heldout_frames"] == sum(len(L) - len(s) for s in subsets) > 0
    assert md["ensemble_mass_weight"] == pytest.approx(w, rel=1e-4, abs=1e-6)
    assert 0 < w < 1  # this case mixes: the test below would pass vacuously at w = 1
    assert md["ensemble_mass_calibrated"] == 1 and md["ensemble_frame_directions"] == len(L)
    flood = np.ones(L.shape[1:], np.float32)
    f_plain, f7 = plain.relight(flood), vitrail.recover_banded(Y, L, g).relight(flood)
    want = np.where(f_plain > 0, w * f_plain + (1 - w) * f7, f_plain)
    np.testing.assert_allclose(cal.relight(flood), want, rtol=1e-4, atol=1e-6 * float(want.max()))
    # Only the weights move: the same terms, each row scaled by one factor.
    a, b = plain.codes(), cal.codes()
    for k in ("row_start", "atom", "dx", "dy"):
        np.testing.assert_array_equal(a[k], b[k])


def test_mass_calibration_never_relights_a_floodlight_below_eq7_on_four_windows():
    """Issue 14's bar for few patterns: a floodlight relit by the default ensemble is never worse
    than eq. (7)'s on the same data (four held-out 32² windows, 8 and 12 Gaussian patterns), and the
    calibration costs the SNR of T nothing measurable (each case within 0.3 dB of the plain mean)."""
    g = vitrail.BandGeometry(camera_size=(32, 32), light_size=(32, 32), window=9)
    flood = np.ones((32, 32, 1), np.float32)
    for seed in range(4):
        sample = sim.glass(vitrail.BandGeometry(camera_size=(48, 48), light_size=(48, 48), window=9), channels=1,
                           material="heterogeneous", seed=10 + seed)
        target = sim.glass(g, channels=1, material="heterogeneous", seed=20 + seed)
        D = vitrail.learn_dictionary(sample.ltm, atoms=64, shift=1, epsilon=0.02, seed=seed, epochs=4)
        yf, T = target.ltm.relight(flood), target.ltm.band()
        for P in (8, 12):
            L = sim.patterns("gaussian", P, light_size=g.light_size, seed=30 + seed)
            Y = sim.observe(target.ltm, L, noise=0.01, seed=40 + seed)
            psnr = lambda x: 10 * np.log10(float(yf.max()) ** 2 / float(np.mean((x - yf) ** 2)))  # noqa: E731
            eq7 = psnr(vitrail.recover_banded(Y, L, g).relight(flood))
            auto = vitrail.recover_sparse(Y, L, g, D)
            plain = vitrail.recover_sparse(Y, L, g, D, ensemble_calibrate_mass=False)
            assert psnr(auto.relight(flood)) >= eq7, (seed, P, psnr(auto.relight(flood)), eq7)
            assert snr(T, auto.decode().band()) >= snr(T, plain.decode().band()) - 0.3, (seed, P)


def test_mass_is_not_calibrated_on_frames_that_repeat_one_sky():
    """Sky frames resolve one or two directions however many they are: a held-out sky frame is a
    near-copy of the kept ones and would reward eq. (7) for fitting the sky (measured: a floodlight
    22 -> 9 dB). There the ensemble stays the plain mean, and the metadata say why."""
    import natural_like

    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(16, 16), window=5)
    sample = sim.glass(vitrail.BandGeometry(camera_size=(32, 32), light_size=(32, 32), window=5), channels=3,
                       material="heterogeneous", seed=21)
    D = vitrail.learn_dictionary(sample.ltm, atoms=48, shift=1, epsilon=0.02, seed=0, epochs=4)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=22).ltm
    L = np.ascontiguousarray(natural_like.frames(g.light_size, 60, seed=4)[:8])
    Y = sim.observe(truth, L, noise=0.01, seed=3)
    auto = vitrail.recover_sparse(Y, L, g, D)
    md = auto.metadata
    assert md["ensemble_members"] == 16 and md["ensemble_mass_calibrated"] == 0
    assert md["ensemble_frame_directions"] <= 2 and "ensemble_mass_weight" not in md
    plain = vitrail.recover_sparse(Y, L, g, D, ensemble_calibrate_mass=False)
    np.testing.assert_array_equal(auto.codes()["weight"], plain.codes()["weight"])


def test_mass_is_not_calibrated_from_a_third_of_the_window_up(case):
    """Measured to help only below P = window²/3 (near P = window² it lost a floodlight 1.6 dB):
    an explicit ensemble with more frames is the plain mean."""
    g, D, L, Y = case  # P = 10 frames, 3 P >= 25 cells
    ens = vitrail.recover_sparse(Y, L, g, D, ensemble=3)
    assert ens.metadata["ensemble_mass_calibrated"] == 0 and "ensemble_mass_weight" not in ens.metadata
    plain = vitrail.recover_sparse(Y, L, g, D, ensemble=3, ensemble_calibrate_mass=False)
    np.testing.assert_array_equal(ens.codes()["weight"], plain.codes()["weight"])
