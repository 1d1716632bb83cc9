"""The Fig. 17 baselines (l1-l2 and block-sparse, both non-negative), the support-compactness
measure, and the judged comparison: under natural light eq. (10) with a learnt dictionary beats
every baseline on compactness and by >= 3 dB when relighting with lights the sky never spans."""
import warnings

import numpy as np
import pytest
from sklearn.linear_model import Lasso

import natural_like
import oracles
import vitrail
import vitrail.simulate as sim


def quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        return fn(*args, **kw)


@pytest.fixture(scope="module")
def controlled():
    """A random compact band behind Gaussian patterns (P > nu), 1% noise."""
    rng = np.random.default_rng(7)
    g = vitrail.BandGeometry(camera_size=(6, 6), light_size=(6, 6), window=5)
    band = oracles.random_band(g, 1, rng, density=0.5)
    truth = vitrail.Ltm.from_band(band, g)
    L = sim.patterns("gaussian", 40, light_size=g.light_size, channels=1, seed=3)
    Y = sim.observe(truth, L, noise=0.01, seed=4)
    return g, truth, Y, L


def pixel_problem(g, Y, L, x, y):
    """(X = L_n^T (P, n), y (P,), cells) for camera pixel (x, y), channel 0, in float64."""
    Ln, cells = oracles.window_measurements(g, L, x, y, 0)
    return Ln.T, np.asarray(Y[:, y, x, 0], np.float64), cells


def row_of(ltm, x, y, cells, c=0):
    return ltm.band()[y, x, c].reshape(-1)[cells].astype(np.float64)


# ---------------------------------------------------------------------------------------------
# l1-l2 with non-negativity (Fig. 17b)


@pytest.mark.parametrize("rule,lam", [("relative", 0.05), ("relative", 0.2), ("fixed", 0.5)])
def test_l1l2_matches_sklearn_positive_lasso(controlled, rule, lam):
    g, _, Y, L = controlled
    est = vitrail.recover_l1l2(Y, L, g, lam, lambda_rule=rule)
    assert est.metadata["method"] == "l1l2-nonneg" and est.metadata["solver_failures"] == 0
    P = Y.shape[0]
    for x, y in [(0, 0), (2, 3), (5, 1), (4, 5)]:
        X, yv, cells = pixel_problem(g, Y, L, x, y)
        penalty = lam * max(0.0, (X.T @ yv).max()) if rule == "relative" else lam
        # sklearn minimises 1/(2P) ||y - X w||^2 + alpha ||w||_1: alpha = lambda / P.
        ref = Lasso(alpha=penalty / P, positive=True, fit_intercept=False, tol=1e-12, max_iter=200000).fit(X, yv)
        ours = row_of(est, x, y, cells)

        def objective(w):
            return 0.5 * np.sum((yv - X @ w) ** 2) + penalty * np.sum(w)

        assert (ours >= 0).all()
        assert objective(ours) <= objective(ref.coef_) * (1 + 1e-6) + 1e-9
        np.testing.assert_allclose(ours, ref.coef_, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(ref.coef_).max()))


def test_l1l2_without_penalty_is_eq7(controlled):
    g, _, Y, L = controlled
    a = vitrail.recover_l1l2(Y, L, g, 0.0)
    b = vitrail.recover_banded(Y, L, g)
    np.testing.assert_allclose(a.band(), b.band(), rtol=1e-5, atol=1e-6)


def test_lambda_max_is_the_smallest_penalty_that_zeroes_a_pixel(controlled):
    g, _, Y, L = controlled
    for fn in (vitrail.recover_l1l2, vitrail.recover_block_sparse):
        assert not fn(Y, L, g, 1.0).band().any()
        assert (fn(Y, L, g, 0.9).band().reshape(36, -1).max(axis=1) > 0).mean() > 0.9


# ---------------------------------------------------------------------------------------------
# block-sparse with non-negativity (Fig. 17c): the non-negative group lasso


def blocks_of(cells, window, block):
    i, j = np.divmod(cells, window)
    key = (i // block) * window + j // block
    return [np.nonzero(key == k)[0] for k in np.unique(key)]


def group_lasso_kkt(X, yv, tau, groups, lam):
    """Worst KKT violation of min 1/2||y - X tau||^2 + lam sum sqrt|g| ||tau_g||, tau >= 0,
    relative to max(||X^T y||_inf, max_i G_ii ||tau||_inf) — derived here, not read from the library."""
    G, b = X.T @ X, X.T @ yv
    grad = G @ tau - b
    worst = 0.0
    for idx in groups:
        lg = lam * np.sqrt(len(idx))
        t, gr = tau[idx], grad[idx]
        norm = np.linalg.norm(t)
        if norm > 0:
            pos = t > 0
            worst = max(worst, np.abs(gr[pos] + lg * t[pos] / norm).max(initial=0.0),
                        np.maximum(0.0, -gr[~pos]).max(initial=0.0))
        else:
            worst = max(worst, np.linalg.norm(np.minimum(gr, 0.0)) - lg)
    return worst / max(np.abs(b).max(), np.diag(G).max() * np.abs(tau).max())


@pytest.mark.parametrize("P", [30, 60])  # below and above nu = 25
def test_block_sparse_satisfies_the_group_lasso_kkt_conditions(P):
    rng = np.random.default_rng(P)
    g = vitrail.BandGeometry(camera_size=(5, 5), light_size=(10, 10), window=5)
    truth = vitrail.Ltm.from_band(oracles.random_band(g, 1, rng, density=0.4), g)
    L = sim.patterns("uniform", P, light_size=g.light_size, channels=1, seed=P)
    Y = sim.observe(truth, L, noise=0.02, seed=1)
    lam = 0.1
    est = vitrail.recover_block_sparse(Y, L, g, lam, block=2)
    md = est.metadata
    assert md["method"] == "block-sparse-nonneg" and md["block"] == 2
    assert md["solver_failures"] == 0 and md["max_kkt_violation"] <= 1e-7
    zero_blocks = 0
    for x in range(5):
        for y in range(5):
            X, yv, cells = pixel_problem(g, Y, L, x, y)
            groups = blocks_of(cells, 5, 2)
            b = X.T @ yv
            lam_max = max(np.linalg.norm(np.maximum(b[idx], 0)) / np.sqrt(len(idx)) for idx in groups)
            tau = row_of(est, x, y, cells)
            # float32 storage of tau limits the check to about 1e-6 relative
            assert group_lasso_kkt(X, yv, tau, groups, lam * lam_max) < 2e-5, (x, y)
            zero_blocks += sum(not tau[idx].any() for idx in groups)
    assert zero_blocks > 0  # the penalty does zero whole blocks


def test_block_of_one_cell_is_the_l1l2_baseline(controlled):
    g, _, Y, L = controlled
    a = vitrail.recover_block_sparse(Y, L, g, 0.05, block=1, tolerance=1e-9)
    b = vitrail.recover_l1l2(Y, L, g, 0.05)
    assert a.metadata["solver_failures"] == 0
    np.testing.assert_allclose(a.band(), b.band(), rtol=1e-4, atol=1e-5 * b.band().max())


def test_block_sparse_flags_non_convergence(controlled):
    g, _, Y, L = controlled
    with pytest.warns(vitrail.VitrailWarning, match="did not reach the KKT tolerance"):
        est = vitrail.recover_block_sparse(Y, L, g, 0.01, max_iterations=2, warm_start=False)
    assert est.metadata["solver_failures"] > 0
    assert est.metadata["max_kkt_violation"] > 1e-7
    assert np.isfinite(est.band()).all() and (est.band() >= 0).all()


def test_underdetermined_baselines_warn():
    g = vitrail.BandGeometry(camera_size=(4, 4), light_size=(8, 8), window=5)
    L = sim.patterns("gaussian", 10, light_size=g.light_size, channels=1, seed=0)
    Y = np.abs(sim.patterns("gaussian", 10, light_size=(4, 4), channels=1, seed=1))
    for fn in (vitrail.recover_l1l2, vitrail.recover_block_sparse):
        with pytest.warns(vitrail.VitrailWarning, match="under-determined: P = 10"):
            est = fn(Y, L, g)
        assert est.metadata["underdetermined"] == 1


@pytest.mark.parametrize("kwargs,match", [
    (dict(lam=-0.1), "lambda must be finite and >= 0"),
    (dict(lam=float("nan")), "lambda must be finite"),
    (dict(lam=1.5), r"must be in \[0, 1\]"),
    (dict(lambda_rule="huber"), "lambda_rule must be 'relative' or 'fixed'"),
    (dict(tolerance=0.0), "tolerance must be in"),
])
def test_bad_arguments_are_refused(controlled, kwargs, match):
    g, _, Y, L = controlled
    for fn in (vitrail.recover_l1l2, vitrail.recover_block_sparse):
        with pytest.raises(ValueError, match=match):
            fn(Y, L, g, **kwargs)
    with pytest.raises(ValueError, match=r"recover_block_sparse: block must be in \[1, window = 5\], got 7"):
        vitrail.recover_block_sparse(Y, L, g, block=7)
    with pytest.raises(ValueError, match="recover_l1l2: 40 observation"):
        vitrail.recover_l1l2(Y, L[:-1], g)


def test_progress_can_cancel(controlled):
    g, _, Y, L = controlled
    seen = []
    for fn in (vitrail.recover_l1l2, vitrail.recover_block_sparse):
        with pytest.raises(vitrail.Cancelled):
            fn(Y, L, g, threads=1, progress=lambda f: seen.append(f) or False)
    assert seen


# ---------------------------------------------------------------------------------------------
# support compactness


def one_pixel_ltm(rows, window=5):
    """An LTM of one camera pixel whose window lies wholly on a window x window light plane."""
    g = vitrail.BandGeometry(camera_size=(1, 1), light_size=(window, window), window=window)
    band = np.asarray(rows, np.float32).reshape(1, 1, -1, window, window)
    return vitrail.Ltm.from_band(band, g)


def test_compactness_is_the_energy_share_off_the_largest_component():
    lobe = np.zeros((5, 5))
    lobe[1:3, 1:3] = [[1.0, 0.5], [0.5, 0.25]]
    lobe[3, 3] = 0.3          # touches the lobe diagonally: inside with 8-connectivity, not 4
    lobe[0, 4] = 0.2          # a separate speck
    lobe[4, 0] = 0.01         # below 2% of the peak: never in the support
    ltm = one_pixel_ltm([lobe])
    energy = (lobe ** 2).sum()
    c8 = vitrail.compactness(ltm)
    assert c8.per_pixel.shape == (1, 1, 1) and c8.rows == 1 and c8.empty_rows == 0
    assert c8.mean == pytest.approx((0.2 ** 2 + 0.01 ** 2) / energy, rel=1e-6)
    c4 = vitrail.compactness(ltm, connectivity=4)
    assert c4.mean == pytest.approx((0.3 ** 2 + 0.2 ** 2 + 0.01 ** 2) / energy, rel=1e-6)
    # a higher threshold drops the weaker cells from the component
    assert vitrail.compactness(ltm, threshold=0.6).mean == pytest.approx(1 - 1.0 / energy, rel=1e-6)


def test_compactness_against_the_truth_and_empty_rows():
    truth = np.zeros((3, 5, 5))
    truth[0, 2, 2], truth[0, 2, 3] = 1.0, 0.5
    truth[1, 1, 1] = 1.0
    # channel 2: an opaque pixel (no true support)
    est = np.zeros((3, 5, 5))
    est[0, 2, 2], est[0, 0, 0] = 0.8, 0.4     # a fifth of its energy off the support
    est[2, 3, 3] = 0.1                         # energy where the truth has none
    c = vitrail.compactness(one_pixel_ltm(est), one_pixel_ltm(truth))
    np.testing.assert_allclose(c.per_pixel.reshape(-1), [0.16 / 0.8, 0.0, 1.0], rtol=1e-6)
    assert c.empty_rows == 2                   # channel 1 has no energy, channel 2 no true support
    assert c.mean == pytest.approx(0.2, rel=1e-6)
    assert c.energy_weighted == pytest.approx((0.16 + 0.01) / (0.8 + 0.01), rel=1e-6)


def test_compactness_refuses_bad_input():
    a = one_pixel_ltm([np.ones((5, 5))])
    with pytest.raises(ValueError, match=r"threshold must be in \[0, 1\)"):
        vitrail.compactness(a, threshold=1.0)
    with pytest.raises(ValueError, match="connectivity must be 4 or 8"):
        vitrail.compactness(a, connectivity=6)
    b = one_pixel_ltm([np.ones((7, 7))], window=7)
    with pytest.raises(ValueError, match="different geometries"):
        vitrail.compactness(a, b)


# ---------------------------------------------------------------------------------------------
# The judged comparison (Fig. 17 measured): natural light, eq. (10) with a learnt K = 256


@pytest.fixture(scope="module")
def fig17():
    g = vitrail.BandGeometry(camera_size=(24, 24), light_size=(24, 24), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=11)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=12)
    D = vitrail.learn_dictionary(sample.ltm, atoms=256, shift=1, epsilon=0.02, seed=0, epochs=6)
    L = natural_like.frames(g.light_size, 60, seed=3)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    # Lights the sky frames do not span: zero-mean random patterns (clipped to light), a
    # checkerboard and a projected line (Figs. 16, 18).
    W, H = g.light_size
    gauss = np.maximum(sim.patterns("gaussian", 6, light_size=g.light_size, channels=1, seed=9), 0)
    checker = ((np.indices((H, W)) // 3).sum(axis=0) % 2).astype(np.float32)[None, ..., None]
    line = np.zeros((1, H, W, 1), np.float32)
    line[0, :, W // 2] = 1
    lights = np.repeat(np.concatenate([gauss, checker, line]), 3, axis=-1)
    return g, target.ltm, D, Y, L, lights


def relit_psnr(est, truth, lights):
    return float(np.mean([vitrail.psnr(est.relight(l), truth.relight(l)) for l in lights]))


def test_eq10_beats_every_fig17_baseline_under_natural_light(fig17):
    g, truth, D, Y, L, lights = fig17
    eq10 = vitrail.recover_sparse(Y, L, g, D)
    assert eq10.metadata["solver_failures"] == 0
    ours = dict(psnr=relit_psnr(eq10, truth, lights), truth=vitrail.compactness(eq10, truth).energy_weighted,
                cc=vitrail.compactness(eq10).mean)
    # Each baseline at the default lambda and at neighbours either side: eq. (10) must win
    # against the baseline's best, not against a badly tuned one.
    baselines = {"l2 (eq. 7)": [lambda: vitrail.recover_banded(Y, L, g)]}
    baselines["l1-l2"] = [lambda lam=lam: vitrail.recover_l1l2(Y, L, g, lam) for lam in (0.001, 0.01, 0.05)]
    baselines["block"] = [lambda lam=lam: vitrail.recover_block_sparse(Y, L, g, lam) for lam in (0.01, 0.05)]
    report = {"eq10": ours}
    for name, runs in baselines.items():
        results = []
        for run in runs:
            est = quiet(run)
            assert est.metadata["solver_failures"] == 0, name
            results.append(dict(psnr=relit_psnr(est, truth, lights), truth=vitrail.compactness(est, truth).energy_weighted,
                                cc=vitrail.compactness(est).mean))
        best = dict(psnr=max(r["psnr"] for r in results), truth=min(r["truth"] for r in results),
                    cc=min(r["cc"] for r in results))
        report[name] = best
        assert ours["truth"] < 0.5 * best["truth"], report
        assert ours["cc"] < 0.5 * best["cc"], report
        assert ours["psnr"] >= best["psnr"] + 3.0, report
    print("\nFig. 17 (best of each baseline's lambdas):",
          {k: {m: round(v, 4) for m, v in r.items()} for k, r in report.items()})


def test_compactness_of_coded_ltms_is_that_of_their_decoded_band(fig17):
    g, truth, D, Y, L, _ = fig17
    coded = vitrail.recover_sparse(Y[:, :8, :8], L, vitrail.BandGeometry(
        camera_size=(8, 8), light_size=g.light_size, window=9, affine=(1, 0, 8, 0, 1, 8)), D, coupled=True)
    assert coded.kind == "coded"
    a, b = vitrail.compactness(coded), vitrail.compactness(coded.decode())
    assert a.mean == pytest.approx(b.mean, rel=1e-6)
    np.testing.assert_allclose(a.per_pixel, b.per_pixel, rtol=1e-6, atol=1e-9)
