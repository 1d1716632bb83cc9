"""Stability suite: every recovery method on the acquisitions where methods fail.

Methods: eq. (7) ``recover_banded``; eq. (10) ``recover_sparse`` per channel and eq. (12)
coupled; the Fig. 17 baselines ``recover_l1l2`` and ``recover_block_sparse``.

"Graceful" means, for every method and every case (``assert_graceful``):
  * no crash, and the result is finite and non-negative (decoded band and a relit image);
  * no hidden failure: a solve that missed its KKT tolerance is counted in
    ``metadata["solver_failures"]`` and announced by a ``VitrailWarning``;
  * the case's own expectation, written next to it: a flag (``underdetermined``,
    ``pixels_missing_frames``) with its warning, a result equal to the one the defect cannot
    change, a quality that degrades but stays useful — or a ``ValueError`` naming the problem.
"""
import warnings

import numpy as np
import pytest

import natural_like
import vitrail
import vitrail.simulate as sim

# The relative KKT tolerance each method's solves are held to: its `tolerance` default. A solve
# is a success exactly when its KKT violation is at most that (NnlsSolver::solve and
# L1BallSolver::solve return Success iff kkt <= tol; the baselines count kkt > tol as a failure),
# so `max_kkt_violation > tolerance` holds exactly when `solver_failures > 0`.
TOLERANCE = {"banded": 1e-10, "sparse": 1e-8, "sparse_coupled": 1e-8, "l1l2": 1e-10, "block_sparse": 1e-7}
DICTIONARY_METHODS = ("sparse", "sparse_coupled")
METHODS = tuple(TOLERANCE)


@pytest.fixture(scope="module")
def world():
    """A 10x10 slab behind a 10x10 light plane, window 5 (nu = 25), and a K = 48 dictionary
    learnt on another slab of the same material."""
    g = vitrail.BandGeometry(camera_size=(10, 10), light_size=(10, 10), window=5)
    big = vitrail.BandGeometry(camera_size=(20, 20), light_size=(20, 20), window=5)
    sample = sim.glass(big, channels=3, material="heterogeneous", seed=21)
    D = vitrail.learn_dictionary(sample.ltm, atoms=48, shift=1, epsilon=0.02, seed=0, epochs=6)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=22).ltm
    return g, truth, D


def gaussian(g, P, seed=0, channels=3):
    L = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=seed)
    return np.ascontiguousarray(np.repeat(L, channels, axis=-1))


def run(method, Y, L, g, D, **kw):
    """(ltm, [warning messages]) of one method, warnings captured."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", vitrail.VitrailWarning)
        if method == "banded":
            ltm = vitrail.recover_banded(Y, L, g, **kw)
        elif method == "sparse":
            ltm = vitrail.recover_sparse(Y, L, g, D, **kw)
        elif method == "sparse_coupled":
            ltm = vitrail.recover_sparse(Y, L, g, D, coupled=True, **kw)
        elif method == "l1l2":
            ltm = vitrail.recover_l1l2(Y, L, g, **kw)
        elif method == "block_sparse":
            ltm = vitrail.recover_block_sparse(Y, L, g, **kw)
        else:
            raise AssertionError(method)
    return ltm, [str(w.message) for w in caught if issubclass(w.category, vitrail.VitrailWarning)]


def assert_graceful(method, ltm, messages):
    band = ltm.decode().band() if ltm.kind == "coded" else ltm.band()
    assert np.isfinite(band).all(), f"{method}: non-finite weights"
    assert (band >= 0).all(), f"{method}: negative weights"
    light = np.random.default_rng(0).random(tuple(ltm.geometry.light_size)[::-1] + (3,)).astype(np.float32)
    assert np.isfinite(ltm.relight(light)).all(), f"{method}: non-finite relit image"
    md = ltm.metadata
    failures, kkt = md["solver_failures"], md["max_kkt_violation"]
    assert np.isfinite(kkt) and kkt >= 0
    assert (failures > 0) == (kkt > TOLERANCE[method]), (
        f"{method}: max KKT violation {kkt:.3e} against tolerance {TOLERANCE[method]:g}, {failures} failures reported")
    if failures > 0:
        assert any("did not reach the KKT tolerance" in m for m in messages), f"{method}: failures without a warning"


def relit_snr(truth, ltm, count=4):
    """SNR (dB) of images relit under white random lights: what an LTM is for, and defined for
    colour-coupled LTMs, whose slots white light cannot tell apart."""
    W, H = truth.geometry.light_size
    rng = np.random.default_rng(99)
    signal = error = 0.0
    for _ in range(count):
        light = np.ascontiguousarray(np.repeat(rng.random((H, W, 1)), 3, axis=-1), dtype=np.float32)
        ref, out = truth.relight(light).astype(np.float64), ltm.relight(light).astype(np.float64)
        signal += (ref ** 2).sum()
        error += ((ref - out) ** 2).sum()
    return 10 * np.log10(signal / max(error, 1e-300))


def snr_of(truth, ltm):
    """The paper's SNR on T; relit SNR for coupled LTMs (eq. 12)."""
    if ltm.coupling == vitrail.Coupling.COUPLED:
        return relit_snr(truth, ltm)
    return vitrail.snr(truth, ltm)


def weights_of(ltm):
    return ltm.decode().band() if ltm.kind == "coded" else ltm.band()


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_fewer_frames_than_unknowns(world, method):
    """P = 12 < nu = 25. Without a dictionary: a result, flagged ``underdetermined`` with a
    warning. With one: that is what eq. (10) is for — flagged, and better than eq. (7)."""
    g, truth, D = world
    L = gaussian(g, 12, seed=1)
    Y = sim.observe(truth, L, noise=0.01, seed=2)
    ltm, msgs = run(method, Y, L, g, D)
    assert_graceful(method, ltm, msgs)
    assert ltm.metadata["underdetermined"] == 1
    if method in DICTIONARY_METHODS:
        eq7, _ = run("banded", Y, L, g, D)
        assert snr_of(truth, ltm) > snr_of(truth, eq7) + 3
    else:
        assert any("under-determined: P = 12" in m for m in msgs), msgs


@pytest.mark.parametrize("cond", [1e2, 1e4, 1e6, 1e8])
@pytest.mark.parametrize("method", METHODS)
def test_condition_numbers(world, method, cond):
    """Illuminations with singular values spread over `cond` (1e2 .. 1e8): a finite result
    whatever the conditioning, solver failures (if any) reported, and quality that falls as
    the conditioning worsens instead of collapsing to garbage at the well-conditioned end."""
    g, truth, D = world
    M, P = 100, 40
    rng = np.random.default_rng(int(np.log10(cond)))
    U, _ = np.linalg.qr(rng.standard_normal((M, P)))
    V, _ = np.linalg.qr(rng.standard_normal((P, P)))
    s = np.logspace(0, -np.log10(cond), P)
    L = ((U * s) @ V.T).T.reshape(P, 10, 10, 1) * np.sqrt(M * P)
    L = np.ascontiguousarray(np.repeat(L, 3, axis=-1), dtype=np.float32)
    Y = sim.observe(truth, L, noise=0.001, seed=3)
    ltm, msgs = run(method, Y, L, g, D)
    assert_graceful(method, ltm, msgs)
    quality = snr_of(truth, ltm)
    assert np.isfinite(quality)
    if cond <= 1e2 and method in ("banded", "sparse"):
        assert quality > 20, quality
    if method in ("banded",) + DICTIONARY_METHODS:
        # Exact but useless is a failure too: each method must say when the light cannot
        # support it (the dictionary's cone tolerates far worse conditioning than eq. 7).
        flagged = ltm.metadata["ill_conditioned_windows"] > 0
        assert flagged == any(m.startswith("ill-conditioned") for m in msgs)
        if quality < (10 if method == "banded" else 5):
            assert flagged, (quality, ltm.metadata["max_window_condition"])
        if cond <= 1e2:
            assert not flagged


@pytest.mark.parametrize("method", DICTIONARY_METHODS)
@pytest.mark.parametrize("cond", [1e2, 1e6])
def test_few_frames_badly_conditioned_are_flagged(world, method, cond):
    """P = 8 zero-mean frames (nu = 25): at condition 1e6 eq. (10) falls to a few dB, and before
    this was flagged only ``underdetermined``. Both flags must speak: the window conditioning
    (at 1e6) and the uniform light the frames leave unresolved, which only the prior then
    bounds (at both). Positive light of the same count — a real acquisition — raises neither,
    and relights far better than the badly conditioned frames."""
    g, truth, D = world
    M, P = 100, 8
    rng = np.random.default_rng(int(np.log10(cond)))
    U, _ = np.linalg.qr(rng.standard_normal((M, P)))
    V, _ = np.linalg.qr(rng.standard_normal((P, P)))
    L = ((U * np.logspace(0, -np.log10(cond), P)) @ V.T).T.reshape(P, 10, 10, 1) * np.sqrt(M * P)
    L = np.ascontiguousarray(np.repeat(L, 3, axis=-1), dtype=np.float32)
    Y = sim.observe(truth, L, noise=0.01, seed=3)
    ltm, msgs = run(method, Y, L, g, D)
    assert_graceful(method, ltm, msgs)
    md = ltm.metadata
    assert md["uniform_light_unseen_windows"] > 50, md["min_uniform_light_seen"]
    assert any(m.startswith("transmittance unresolved") for m in msgs), msgs
    if cond >= 1e6:
        assert md["ill_conditioned_windows"] > 50 and md["max_window_condition"] > 1e5
        assert any(m.startswith("ill-conditioned") for m in msgs), msgs
    else:
        assert md["ill_conditioned_windows"] == 0
    # The same number of positive frames: nothing to flag.
    for positive in (np.abs(gaussian(g, P, seed=1)), natural_like.frames(g.light_size, P, seed=4)):
        Yp = sim.observe(truth, positive, noise=0.01, seed=3)
        ok, msgs = run(method, Yp, positive, g, D)
        assert ok.metadata["uniform_light_unseen_windows"] == 0, ok.metadata["min_uniform_light_seen"]
        assert ok.metadata["ill_conditioned_windows"] == 0, ok.metadata["max_window_condition"]
        assert not any(m.startswith(("ill-conditioned", "transmittance")) for m in msgs), msgs
        if cond >= 1e6:
            assert relit_snr(truth, ok) > relit_snr(truth, ltm) + 3


@pytest.mark.parametrize("method", METHODS)
def test_channels_conditioned_differently(world, method):
    """Red lit by Gaussian patterns, green by smooth sky-like frames, blue by a nearly constant
    light (rank one plus 1e-4 jitter): finite and flagged where needed; the red channel, the
    only well-conditioned one, is recovered best by the per-channel methods."""
    g, truth, D = world
    P = 40
    L = np.empty((P, 10, 10, 3), np.float32)
    L[..., 0] = gaussian(g, P, seed=4, channels=1)[..., 0]
    L[..., 1] = natural_like.ensemble(g.light_size, P, seed=5, channels=1)[..., 0]
    L[..., 2] = 1 + 1e-4 * np.random.default_rng(6).standard_normal((P, 10, 10))
    Y = sim.observe(truth, L, noise=0.01, seed=7)
    ltm, msgs = run(method, Y, L, g, D)
    assert_graceful(method, ltm, msgs)
    if method in ("banded", "sparse", "l1l2"):
        band = weights_of(ltm)
        t = truth.band()
        err = [((band[:, :, c] - t[:, :, c]) ** 2).sum() / (t[:, :, c] ** 2).sum() for c in range(3)]
        assert err[0] < err[2], err


@pytest.mark.parametrize("method", METHODS)
def test_noise_from_zero_to_ten_percent(world, method):
    """Noise 0, 0.1%, 1%, 10%: finite at every level, and quality that degrades with noise
    (10% never beats noise-free by more than rounding)."""
    g, truth, D = world
    L = gaussian(g, 40, seed=8)
    quality = []
    for noise in (0.0, 0.001, 0.01, 0.1):
        Y = sim.observe(truth, L, noise=noise, seed=9)
        ltm, msgs = run(method, Y, L, g, D)
        assert_graceful(method, ltm, msgs)
        quality.append(snr_of(truth, ltm))
    assert all(np.isfinite(quality)) or quality[0] == np.inf
    assert quality[-1] < quality[0] + 0.1, quality
    assert quality[-1] > -3, quality  # still a fit, not a blow-up


@pytest.mark.parametrize("method", METHODS)
def test_clipped_observations(world, method):
    """A tenth of the observations saturated at the 90th percentile: the clip is found in the
    stack, every clipped value is left out of its pixel's fit, counted and announced — and that
    beats fitting them as values. Unclipped data are not touched; a given level is honoured."""
    g, truth, D = world
    L = np.abs(gaussian(g, 40, seed=10))
    clean = sim.observe(truth, L, noise=0.01, seed=11)
    clip = float(np.percentile(clean, 90))
    Y = sim.observe(truth, L, noise=0.01, seed=11, clip=clip)
    clipped = int((Y == np.float32(clip)).sum())
    assert clipped > 0.05 * Y.size
    ltm, msgs = run(method, Y, L, g, D)
    assert_graceful(method, ltm, msgs)
    md = ltm.metadata
    assert md["saturated_observations"] == clipped
    assert md["saturation_level"] == pytest.approx(clip, rel=1e-6)
    assert any(m.startswith(f"saturated: {clipped} observation(s)") for m in msgs), msgs
    used, used_msgs = run(method, Y, L, g, D, saturation=None)
    assert used.metadata["saturated_observations"] == 0 and "saturation_level" not in used.metadata
    assert not any(m.startswith("saturated") for m in used_msgs)
    ref, ref_msgs = run(method, clean, L, g, D)
    assert ref.metadata["saturated_observations"] == 0 and "saturation_level" not in ref.metadata
    assert snr_of(truth, ltm) <= snr_of(truth, ref) + 0.5
    if method in ("banded",) + DICTIONARY_METHODS:
        # Measured: +13 to +20 dB of SNR of T over fitting the clipped values.
        assert snr_of(truth, ltm) > snr_of(truth, used) + 5, (snr_of(truth, ltm), snr_of(truth, used))
    else:
        # The penalised baselines' own bias dominates (12 dB on clean data), and the frames
        # left out are the bright pixels' most telling ones (measured, relit: l1l2 -1.9 dB,
        # block-sparse -0.9 dB; at a 3% clip 0.0 and -0.9 dB). Flagged all the same.
        assert relit_snr(truth, ltm) > relit_snr(truth, used) - 2.5
    # A level below the clip leaves out more; the same level given by hand is the automatic run.
    lower, _ = run(method, Y, L, g, D, saturation=0.5 * clip)
    assert lower.metadata["saturated_observations"] > clipped
    given, _ = run(method, Y, L, g, D, saturation=clip)
    np.testing.assert_array_equal(weights_of(given), weights_of(ltm))


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), "max", [1.0]])
@pytest.mark.parametrize("method", METHODS)
def test_bad_saturation_is_refused(world, method, bad):
    g, truth, D = world
    L = np.abs(gaussian(g, 30, seed=10))
    Y = sim.observe(truth, L, noise=0.01, seed=11)
    with pytest.raises(ValueError, match=r"saturation must be 'auto', None .* or a positive level"):
        run(method, Y, L, g, D, saturation=bad)


@pytest.mark.parametrize("method", METHODS)
def test_nan_and_inf_observations(world, method):
    """NaN, +Inf and -Inf camera pixels in some frames: those frames are left out of those
    pixels' fits, counted in ``pixels_missing_frames`` and announced; the rest is unchanged."""
    g, truth, D = world
    L = gaussian(g, 40, seed=12)
    Y = sim.observe(truth, L, noise=0.01, seed=13)
    bad = Y.copy()
    bad[2, 3, 4, 0] = np.nan
    bad[7, 5, 5, :] = np.inf
    bad[9, 0, 0, 2] = -np.inf
    ltm, msgs = run(method, bad, L, g, D)
    assert_graceful(method, ltm, msgs)
    assert ltm.metadata["pixels_missing_frames"] == 5
    assert any("non-finite observations" in m for m in msgs), msgs
    ref, _ = run(method, Y, L, g, D)
    assert abs(snr_of(truth, ltm) - snr_of(truth, ref)) < 0.5


@pytest.mark.parametrize("value", [np.nan, np.inf])
@pytest.mark.parametrize("method", METHODS)
def test_non_finite_illumination_is_refused(world, method, value):
    """A non-finite light value cannot be skipped per pixel (it is in every window that sees
    it): a ValueError naming the frame and the pixel."""
    g, truth, D = world
    L = gaussian(g, 40, seed=14)
    Y = sim.observe(truth, L, noise=0.01, seed=15)
    L[3, 6, 2, 1] = value
    with pytest.raises(ValueError, match=r"frame 3.*"):
        run(method, Y, L, g, D)


@pytest.mark.parametrize("method", METHODS)
def test_black_frames(world, method):
    """Night frames (light and observation black) carry no information: the result equals the
    one without them where it is unique (eq. 7 and the baselines' weights) and is as good where
    it is not (codes). A lens-cap acquisition — every light frame black — is refused."""
    g, truth, D = world
    L = gaussian(g, 40, seed=16)
    Y = sim.observe(truth, L, noise=0.01, seed=17)
    Lb, Yb = L.copy(), Y.copy()
    Lb[[3, 11, 25]] = 0
    Yb[[3, 11, 25]] = 0
    keep = [p for p in range(40) if p not in (3, 11, 25)]
    with_black, msgs = run(method, Yb, Lb, g, D)
    assert_graceful(method, with_black, msgs)
    without, _ = run(method, np.ascontiguousarray(Y[keep]), np.ascontiguousarray(L[keep]), g, D)
    if method in DICTIONARY_METHODS:
        # The codes are not unique, so the black frames move the result a little either way
        # (the codes' pruning counts frames): over 8 draws of patterns and noise, -0.07…+0.22 dB
        # for eq. (10). Eq. (12)'s codes are chaotic besides (white light leaves the coupled slots
        # interchangeable): a 1e-6 relative perturbation of Y alone, no black frame, moves its
        # relit SNR by up to 0.6 dB, and the black frames by -1.4…+0.6 dB as rounding in the
        # simulated observations changes. So: eq. (10) must not lose on average (0.1 dB) nor much
        # on any draw; eq. (12) must show no loss beyond its rounding noise.
        gains = [relit_snr(truth, with_black) - relit_snr(truth, without)]
        for seed in range(1, 6):
            L2 = gaussian(g, 40, seed=16 + 7 * seed)
            Y2 = sim.observe(truth, L2, noise=0.01, seed=17 + 7 * seed)
            Lb2, Yb2 = L2.copy(), Y2.copy()
            Lb2[[3, 11, 25]] = 0
            Yb2[[3, 11, 25]] = 0
            gains.append(relit_snr(truth, run(method, Yb2, Lb2, g, D)[0]) -
                         relit_snr(truth, run(method, np.ascontiguousarray(Y2[keep]), np.ascontiguousarray(L2[keep]),
                                              g, D)[0]))
        mean_floor, worst_floor = (-0.1, -0.5) if method == "sparse" else (-0.5, -2.0)
        assert np.mean(gains) > mean_floor, gains
        assert min(gains) > worst_floor, gains
    else:
        a, b = weights_of(with_black), weights_of(without)
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4 * b.max())
    with pytest.raises(ValueError, match="every illumination is zero"):
        run(method, Y, np.zeros_like(L), g, D)


@pytest.mark.parametrize("method", METHODS)
def test_duplicated_frames(world, method):
    """Every frame twice: the same information, so the same result, and 16 distinct frames
    (< nu = 25) stay under-determined although P = 32 > nu — flagged as such."""
    g, truth, D = world
    L = gaussian(g, 16, seed=18)
    Y = sim.observe(truth, L, noise=0.01, seed=19)
    L2, Y2 = np.ascontiguousarray(np.concatenate([L, L])), np.ascontiguousarray(np.concatenate([Y, Y]))
    twice, msgs = run(method, Y2, L2, g, D)
    assert_graceful(method, twice, msgs)
    once, _ = run(method, Y, L, g, D)
    if method not in DICTIONARY_METHODS:
        assert twice.metadata["underdetermined"] == 1
        assert any("under-determined" in m for m in msgs), msgs
        assert abs(snr_of(truth, twice) - snr_of(truth, once)) < 0.05
    else:
        # The codes' pruning counts frames (measured: up to +0.9 dB from the repeats): repeats
        # must not cost quality.
        assert snr_of(truth, twice) > snr_of(truth, once) - 0.1


@pytest.mark.parametrize("method", METHODS)
def test_illumination_misregistered_by_one_pixel(world, method):
    """The light plane recorded one pixel to the right of where it was: finite and graceful,
    with a quality loss against the registered acquisition (the error is in the model, so no
    flag can see it; eq. (11)'s shifts absorb it — checked below)."""
    g, truth, D = world
    L = gaussian(g, 40, seed=20)
    Y = sim.observe(truth, L, noise=0.01, seed=21)
    shifted = np.ascontiguousarray(np.roll(L, 1, axis=2))
    ltm, msgs = run(method, Y, shifted, g, D)
    assert_graceful(method, ltm, msgs)
    ref, _ = run(method, Y, L, g, D)
    assert snr_of(truth, ltm) < snr_of(truth, ref)


def test_shifts_absorb_a_misregistration(world):
    """Eq. (11) with delta = 1 absorbs part of a one-pixel misregistration that eq. (10) cannot
    (measured: 20.9 against 18.6 dB relit PSNR)."""
    g, truth, D = world
    L = gaussian(g, 40, seed=20)
    Y = sim.observe(truth, L, noise=0.01, seed=21)
    shifted = np.ascontiguousarray(np.roll(L, 1, axis=2))
    plain, _ = run("sparse", Y, shifted, g, D)
    # explicit mode: "auto" may judge 40 Gaussian frames too few to resolve the translated atoms
    moved, msgs = run("sparse", Y, shifted, g, D, shift=1, shift_mode="joint")
    assert_graceful("sparse", moved, msgs)
    # compare relit images (the shifted LTM's window is wider than the truth's)
    lights = np.abs(gaussian(g, 4, seed=22))
    ref = [truth.relight(np.ascontiguousarray(np.roll(l, -1, axis=1))) for l in lights]
    p_plain = np.mean([vitrail.psnr(plain.relight(l), r) for l, r in zip(lights, ref)])
    p_moved = np.mean([vitrail.psnr(moved.relight(l), r) for l, r in zip(lights, ref)])
    assert p_moved > p_plain + 1, (p_plain, p_moved)


def test_tolerances_are_the_defaults():
    """The tolerances above are the ones the recoveries use when none is given."""
    import inspect

    functions = {"banded": vitrail.recover_banded, "sparse": vitrail.recover_sparse,
                 "sparse_coupled": vitrail.recover_sparse, "l1l2": vitrail.recover_l1l2,
                 "block_sparse": vitrail.recover_block_sparse}
    for method, fn in functions.items():
        assert inspect.signature(fn).parameters["tolerance"].default == TOLERANCE[method], method


def test_coupled_slots_reading_one_plane_are_judged_once(world):
    """Eq. (12) with red and green light identical: those slots are one measurement (stacked,
    they would make every window singular); well-conditioned light is not flagged."""
    g, truth, D = world
    L = np.empty((60, 10, 10, 3), np.float32)
    L[..., 0] = L[..., 1] = np.abs(gaussian(g, 60, seed=30, channels=1)[..., 0])
    L[..., 2] = np.abs(gaussian(g, 60, seed=31, channels=1)[..., 0])
    Y = sim.observe(truth, L, noise=0.01, seed=32)
    ltm, msgs = run("sparse_coupled", Y, L, g, D)
    assert_graceful("sparse_coupled", ltm, msgs)
    assert ltm.metadata["ill_conditioned_windows"] == 0, ltm.metadata["max_window_condition"]
    assert ltm.metadata["max_window_condition"] < 1e3
