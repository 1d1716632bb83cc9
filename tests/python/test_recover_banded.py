"""Controlled one-off recovery, eq. (7): vitrail.recover_banded.

Data are synthesised here: a random non-negative T with compact support inside each window
(structural zeros at 0), Gaussian illuminations L, and Y = T L through the scipy.sparse oracle.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.optimize

import oracles
import vitrail


def acquisition(g, channels, P, rng, light_channels=None, noise=0.0, density=0.7):
    """(truth band, L (P, H_l, W_l, C_l), Y (P, H_c, W_c, C)), float32."""
    cl = channels if light_channels is None else light_channels
    band = oracles.random_band(g, channels, rng, density=density)
    truth = vitrail.Ltm.from_band(band, g)
    wl, hl = g.light_size
    L = rng.standard_normal((P, hl, wl, cl)).astype(np.float32)
    T = oracles.sparse_T(truth)
    Y = np.stack([oracles.relight_oracle(truth, L[p], T) for p in range(P)])
    if noise:
        Y = Y + noise * rng.standard_normal(Y.shape)
    return band, L, Y.astype(np.float32)


def recover_quietly(*args, **kw):
    """recover_banded, failing the test if it warns (the well-posed cases must not)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", vitrail.VitrailWarning)
        return vitrail.recover_banded(*args, **kw)


def assert_recovered(band, truth, rel=1e-4):
    assert band.shape == truth.shape and band.dtype == np.float32
    assert np.all(np.isfinite(band)) and np.all(band >= 0)
    err = np.abs(band.astype(np.float64) - truth)
    assert np.linalg.norm(err) <= rel * np.linalg.norm(truth)
    assert err.max() <= rel * np.abs(truth).max()


RECOVERY_GEOMETRIES = [
    ("finer-camera-int", dict(camera_size=(12, 10), light_size=(6, 5), window=3)),
    ("finer-camera-non-int", dict(camera_size=(12, 10), light_size=(5, 4), window=3)),
    ("non-integer-ratio", dict(camera_size=(7, 5), light_size=(3, 11), window=3)),
    ("coarser-camera", dict(camera_size=(4, 3), light_size=(10, 9), window=5)),
    ("equal-sizes-w5", dict(camera_size=(6, 5), light_size=(6, 5), window=5)),
    ("w1", dict(camera_size=(9, 7), light_size=(5, 4), window=1)),
    ("affine-off-plane", dict(camera_size=(6, 6), light_size=(5, 5), window=3,
                              affine=(1.0, 0.0, -4.0, 0.0, 1.0, 3.0))),
    # Shared anchors that are not neighbours in camera order (scale 1/2 with shear).
    ("affine-scale-shear", dict(camera_size=(10, 8), light_size=(7, 6), window=3,
                                affine=(0.5, 0.25, 0.125, -0.125, 0.75, 0.5))),
]


@pytest.mark.parametrize("kw", [k for _, k in RECOVERY_GEOMETRIES], ids=[i for i, _ in RECOVERY_GEOMETRIES])
@pytest.mark.parametrize("channels,light_channels", [(1, 1), (3, 1), (3, 3)], ids=["grey", "white", "rgb"])
def test_exact_recovery_from_noise_free_data(kw, channels, light_channels, rng):
    g = vitrail.BandGeometry(**kw)
    P = g.nu + 8
    truth, L, Y = acquisition(g, channels, P, rng, light_channels)
    ltm = recover_quietly(Y, L, g)
    assert ltm.geometry == g and ltm.channels == channels
    assert ltm.coupling == vitrail.Coupling.PER_CHANNEL
    band = ltm.band()
    assert_recovered(band, truth)
    # Border pixels (truncated windows) are recovered too, and structural zeros stay exactly 0.
    idx = oracles.window_light_index(g)
    off = np.broadcast_to((idx < 0)[:, :, None], band.shape)
    assert np.all(band[off] == 0)
    assert_recovered(band[0], truth[0])
    assert_recovered(band[:, -1], truth[:, -1])
    md = ltm.metadata
    assert md["method"] == "eq7-nnls"
    assert md["patterns"] == P and md["window"] == g.window
    assert md["underdetermined"] == 0 and md["solver_failures"] == 0
    assert md["pixels_missing_frames"] == 0
    assert 0 <= md["max_kkt_violation"] <= 1e-6
    wc, hc = g.camera_size
    assert md["solves"] == wc * hc * channels
    # One Gram per distinct window and light plane (white light: one plane for every channel).
    planes = 1 if light_channels == 1 else channels
    assert md["light_planes"] == planes
    assert md["grams"] == oracles.distinct_windows(g) * planes
    assert "warning" not in md


def test_gram_sharing_when_camera_is_finer_than_light(rng):
    # 3 x 3.5 camera pixels per light pixel: far fewer Grams than pixels.
    g = vitrail.BandGeometry(camera_size=(15, 14), light_size=(5, 4), window=3)
    truth, L, Y = acquisition(g, 3, 16, rng, light_channels=1)
    ltm = recover_quietly(Y, L, g)
    assert ltm.metadata["grams"] == 20 == oracles.distinct_windows(g)
    assert ltm.metadata["solves"] == 15 * 14 * 3
    assert_recovered(ltm.band(), truth)


def test_white_light_as_one_or_three_identical_channels(rng):
    g = vitrail.BandGeometry(camera_size=(10, 8), light_size=(7, 5), window=3)
    truth, L1, Y = acquisition(g, 3, 15, rng, light_channels=1)
    L3 = np.repeat(L1, 3, axis=3)
    a = recover_quietly(Y, L1, g)
    b = recover_quietly(Y, L3, g)
    np.testing.assert_array_equal(a.band(), b.band())
    assert a.metadata["light_planes"] == b.metadata["light_planes"] == 1
    assert a.metadata["grams"] == b.metadata["grams"] == oracles.distinct_windows(g)
    assert_recovered(a.band(), truth)


def test_three_different_light_channels_make_three_planes(rng):
    g = vitrail.BandGeometry(camera_size=(10, 8), light_size=(7, 5), window=3)
    truth, L, Y = acquisition(g, 3, 15, rng, light_channels=3)
    # Two equal channels and one different: two planes.
    L2 = L.copy()
    L2[..., 2] = L2[..., 0]
    band2 = truth.copy()
    T = oracles.sparse_T(vitrail.Ltm.from_band(band2, g))
    Y2 = np.stack([oracles.relight_oracle(vitrail.Ltm.from_band(band2, g), L2[p], T) for p in range(15)])
    ltm = recover_quietly(Y, L, g)
    assert ltm.metadata["light_planes"] == 3
    assert ltm.metadata["grams"] == 3 * oracles.distinct_windows(g)
    assert_recovered(ltm.band(), truth)
    ltm2 = recover_quietly(Y2.astype(np.float32), L2, g)
    assert ltm2.metadata["light_planes"] == 2
    assert ltm2.metadata["grams"] == 2 * oracles.distinct_windows(g)
    assert_recovered(ltm2.band(), truth)


@pytest.mark.parametrize("kw", [dict(camera_size=(6, 5), light_size=(4, 3), window=3),
                                dict(camera_size=(3, 4), light_size=(7, 6), window=5)])
def test_agrees_with_scipy_per_pixel_on_noisy_data(kw, rng):
    g = vitrail.BandGeometry(**kw)
    P = g.nu + 6
    truth, L, Y = acquisition(g, 3, P, rng, light_channels=3, noise=0.05)
    ltm = recover_quietly(Y, L, g)
    band = ltm.band().astype(np.float64)
    wc, hc = g.camera_size
    w = g.window
    active = 0
    for y in range(hc):
        for x in range(wc):
            for c in range(3):
                Ln, cells = oracles.window_measurements(g, L, x, y, c)
                yn = Y[:, y, x, c].astype(np.float64)
                tau = band[y, x, c].reshape(w * w)
                assert np.all(tau[np.setdiff1d(np.arange(w * w), cells)] == 0)
                t = tau[cells]
                xs, _ = scipy.optimize.nnls(Ln.T, yn, maxiter=100 * len(cells))
                f = 0.5 * np.sum((Ln.T @ t - yn) ** 2)
                fs = 0.5 * np.sum((Ln.T @ xs - yn) ** 2)
                # Ours is stored in float32: allow the second-order loss of rounding it.
                assert f <= fs * (1 + 1e-6) + 1e-10 * float(yn @ yn), (x, y, c, f, fs)
                # KKT of eq. (7) on this pixel, to float32 storage precision.
                G, b = Ln @ Ln.T, Ln @ yn
                grad = G @ t - b
                tol = 1e-5 * (np.abs(b).max() + np.abs(G).max() * np.abs(t).max())
                assert np.all(grad >= -tol), (x, y, c)
                assert np.all(np.abs(grad[t > 0]) <= tol), (x, y, c)
                active += int(np.sum(t == 0))
    assert active > 0  # noise makes some constraints active: the comparison is not vacuous


def test_warning_points_at_the_caller(rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    truth, L, Y = acquisition(g, 1, 4, rng)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vitrail.recover_banded(Y, L, g)
    ours = [w for w in caught if issubclass(w.category, vitrail.VitrailWarning)]
    assert len(ours) == 1
    assert ours[0].filename == __file__


@pytest.mark.parametrize("P", [9, 5, 1])
def test_underdetermined_warns_and_stays_feasible(P, rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)  # nu = 9
    truth, L, Y = acquisition(g, 3, P, rng, light_channels=3)
    with pytest.warns(vitrail.VitrailWarning, match=rf"under-determined: P = {P} .*nu = 9"):
        ltm = vitrail.recover_banded(Y, L, g)
    md = ltm.metadata
    assert md["underdetermined"] == 1
    assert "under-determined" in md["warning"]
    band = ltm.band()
    assert np.all(np.isfinite(band)) and np.all(band >= 0)
    # A non-negative exact solution exists (the truth): the returned one fits the data too.
    fit = ltm.relight_stack(L)
    assert np.abs(fit - Y).max() <= 1e-4 * np.abs(Y).max()
    # ... and is the sparse (basic) solution: at most P non-zeros per pixel-channel.
    nnz = np.count_nonzero(band.reshape(-1, 9), axis=1)
    assert nnz.max() <= P


def test_p_equal_nu_plus_one_is_determined(rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    truth, L, Y = acquisition(g, 1, 10, rng)
    ltm = recover_quietly(Y, L, g)
    assert ltm.metadata["underdetermined"] == 0
    assert_recovered(ltm.band(), truth)


def test_non_finite_observations_are_skipped(rng):
    g = vitrail.BandGeometry(camera_size=(12, 10), light_size=(6, 5), window=3)
    truth, L, Y = acquisition(g, 3, 20, rng, light_channels=3)
    Y[5, 2, 3, 1] = np.nan          # one frame of one pixel-channel
    Y[4, 0, 0, :] = np.inf          # one frame of a corner pixel, every channel
    Y[[1, 2, 7], 9, 11, 2] = -np.inf  # three frames of the other corner
    Y[:, 6, 6, 0] = np.nan          # every frame: nothing to fit
    with pytest.warns(vitrail.VitrailWarning, match="non-finite observations"):
        ltm = vitrail.recover_banded(Y, L, g)
    assert ltm.metadata["pixels_missing_frames"] == 1 + 3 + 1 + 1
    band = ltm.band()
    assert np.all(np.isfinite(band)) and np.all(band >= 0)
    np.testing.assert_array_equal(band[6, 6, 0], 0.0)
    keep = np.ones(band.shape, bool)
    keep[6, 6, 0] = False
    err = np.abs(band.astype(np.float64) - truth)[keep]
    assert err.max() <= 1e-4 * np.abs(truth).max()
    for (y, x, c) in [(2, 3, 1), (0, 0, 0), (0, 0, 2), (9, 11, 2)]:
        assert_recovered(band[y, x, c], truth[y, x, c])


def test_threads_and_warm_start_do_not_change_the_answer(rng):
    g = vitrail.BandGeometry(camera_size=(14, 12), light_size=(9, 7), window=3)
    truth, L, Y = acquisition(g, 3, 14, rng, light_channels=3, noise=0.02)
    a = recover_quietly(Y, L, g, threads=1)
    b = recover_quietly(Y, L, g, threads=2)
    np.testing.assert_array_equal(a.band(), b.band())
    c = recover_quietly(Y, L, g, threads=2, warm_start=False)
    np.testing.assert_allclose(c.band(), a.band(), rtol=0, atol=1e-5 * a.band().max())


def test_float64_and_strided_inputs_are_accepted(rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    truth, L, Y = acquisition(g, 1, 12, rng)
    ref = recover_quietly(Y, L, g).band()
    np.testing.assert_array_equal(recover_quietly(Y.astype(np.float64), L.astype(np.float64), g).band(), ref)
    Yf = np.asfortranarray(Y)
    np.testing.assert_array_equal(recover_quietly(Yf, L, g).band(), ref)


def test_non_finite_illumination_names_the_frame(rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    truth, L, Y = acquisition(g, 3, 12, rng, light_channels=3)
    L[7, 1, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"illumination frame 7 .*\(x=2, y=1\), channel 1"):
        vitrail.recover_banded(Y, L, g)
    L[7, 1, 2, 1] = 0
    L[3, 0, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"illumination frame 3"):
        vitrail.recover_banded(Y, L, g)


@pytest.mark.parametrize("which,match", [
    ("P", r"5 observation\(s\) but 12 illumination\(s\)"),
    ("camera", r"observations are 7x6 \(W x H\) but the geometry's camera is 8x6"),
    ("light", r"illuminations are 4x2 \(W x H\) but the geometry's light plane is 4x3"),
    ("channels-y1-l3", r"illuminations have 3 channel\(s\) and observations 1"),
    ("channels-l2", r"illuminations have 2 channel\(s\) and observations 3"),
    ("ndim", r"expected shape \(P, H, W, C\), got \(12, 6, 8\)"),
])
def test_mismatched_inputs_name_the_numbers(which, match, rng):
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    truth, L, Y = acquisition(g, 3, 12, rng, light_channels=3)
    args = {
        "P": (Y[:5], L),
        "camera": (Y[:, :, :7], L),
        "light": (Y, L[:, :2]),
        "channels-y1-l3": (Y[..., :1], L),
        "channels-l2": (Y, L[..., :2]),
        "ndim": (Y[..., 0], L),
    }[which]
    with pytest.raises(ValueError, match=match):
        vitrail.recover_banded(*args, g)


def test_progress_is_increasing_and_ends_at_one(rng):
    g = vitrail.BandGeometry(camera_size=(12, 10), light_size=(6, 5), window=3)
    truth, L, Y = acquisition(g, 1, 12, rng)
    for threads in (1, 2):
        seen = []
        recover_quietly(Y, L, g, threads=threads, progress=lambda f: seen.append(f))
        assert len(seen) >= 2
        assert all(0.0 <= f <= 1.0 for f in seen)
        assert seen[-1] == 1.0
        assert seen[0] < 1.0  # reported as it went, not only at the end
        if threads == 1:
            # Order is only deterministic on one thread (see ProgressTracker::advance).
            assert all(b >= a for a, b in zip(seen, seen[1:])), seen
    # Returning None or True means "go on".
    recover_quietly(Y, L, g, progress=lambda f: True)


def test_progress_returning_false_cancels(rng):
    g = vitrail.BandGeometry(camera_size=(12, 10), light_size=(6, 5), window=3)
    truth, L, Y = acquisition(g, 1, 12, rng)
    calls = []

    def stop(f):
        calls.append(f)
        return False

    with pytest.raises(vitrail.Cancelled, match="cancelled"):
        vitrail.recover_banded(Y, L, g, threads=1, progress=stop)
    assert len(calls) == 1 and calls[0] < 1.0  # stopped at the first report
    assert issubclass(vitrail.Cancelled, vitrail.Error)


def test_progress_exception_propagates(rng):
    g = vitrail.BandGeometry(camera_size=(12, 10), light_size=(6, 5), window=3)
    truth, L, Y = acquisition(g, 1, 12, rng)

    def boom(f):
        raise ZeroDivisionError("from the callback")

    with pytest.raises(ZeroDivisionError, match="from the callback"):
        vitrail.recover_banded(Y, L, g, progress=boom)


@pytest.mark.parametrize("warm_start", [True, False])
def test_underdetermined_solution_is_basic(warm_start):
    # banded.h: under P <= nu the returned minimiser is the sparse one Lawson-Hanson reaches from
    # zero: at most P non-zeros per pixel-channel, with or without warm starts.
    g = vitrail.BandGeometry(camera_size=(8, 6), light_size=(4, 3), window=3)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        for P in (1, 2, 3, 5):
            truth, L, Y = acquisition(g, 3, P, rng, light_channels=3)
            with pytest.warns(vitrail.VitrailWarning):
                ltm = vitrail.recover_banded(Y, L, g, warm_start=warm_start)
            nnz = np.count_nonzero(ltm.band().reshape(-1, 9), axis=1)
            assert nnz.max() <= P, (seed, P, np.nonzero(nnz > P)[0])


def test_progress_exception_on_the_final_report_propagates():
    # common.h: raising in the callback cancels and "the Python error is re-raised after". With
    # more than 200 anchor rows the last row's report is throttled, so the only call with 1.0
    # comes from the final completion report; an exception there must not be swallowed.
    g = vitrail.BandGeometry(camera_size=(1, 400), light_size=(1, 400), window=1)
    rng = np.random.default_rng(3)
    L = rng.standard_normal((3, 400, 1, 1)).astype(np.float32)
    Y = np.abs(rng.standard_normal((3, 400, 1, 1))).astype(np.float32)
    seen = []

    def fail_at_end(f):
        seen.append(f)
        if f == 1.0:
            raise ZeroDivisionError("raised on the final report")

    with pytest.raises(ZeroDivisionError, match="final report"):
        vitrail.recover_banded(Y, L, g, threads=1, progress=fail_at_end)
    assert seen[-1] == 1.0


def test_sky_frames_same_bits_on_any_thread_count():
    """Under sky frames the NNLS warm path switches to Lawson-Hanson per row of windows
    (docs/decisions.md, "NNLS warm starts"); that choice must not depend on which thread ran the
    row before: one thread and two give the same bits, and every solve is certified."""
    import natural_like
    import vitrail.simulate as sim

    g = vitrail.BandGeometry(camera_size=(40, 36), light_size=(16, 14), window=9)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=5).ltm
    L = natural_like.frames(g.light_size, 100, seed=6)
    Y = sim.observe(truth, L, noise=0.01, seed=7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)  # skies: ill-conditioned windows
        a = vitrail.recover_banded(Y, L, g, threads=1)
        b = vitrail.recover_banded(Y, L, g, threads=2)
    np.testing.assert_array_equal(a.band(), b.band())
    assert a.metadata["solver_failures"] == 0 and a.metadata["max_kkt_violation"] <= 1e-10
    # The path taken: fewer sweeps handed over than solves (most rows chose Lawson-Hanson).
    assert a.metadata["fallbacks"] < 0.2 * a.metadata["solves"]
