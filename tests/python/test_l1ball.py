"""The l1-ball solver of eqs. (10)-(12) (and its penalised form) against external oracles.

Oracles: scipy's SLSQP on the constrained problem, scikit-learn's positive Lasso on the
penalised one, vitrail.nnls_gram for mu = inf, SPAMS' lasso (mode 0) when installed, and the
KKT conditions / duality gap computed here from their definitions. Objective everywhere:
f(a) = 1/2 a'Qa - q'a, with Q = A A', q = A y (A is K x P, the paper's D L_n).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

import vitrail


# ------------------------------------------------------------------------------------------
# helpers

def problem(rng, K, P, kind="uniform"):
    """(A, y, Q, q): A (K, P) with rows the atoms' responses."""
    if kind == "gauss":
        A = rng.standard_normal((K, P))
        y = rng.standard_normal(P)
    elif kind == "natural":  # positive, nearly rank 2: ill-conditioned natural light
        A = rng.random((K, 2)) @ (1 + 0.2 * rng.random((2, P))) + 1e-3 * rng.random((K, P))
        y = rng.random(P)
    else:
        A = rng.random((K, P))
        y = rng.random(P)
    return A, y, A @ A.T, A @ y


def f(Q, q, a):
    return 0.5 * a @ Q @ a - q @ a


def slsqp(Q, q, mu, groups=1, lam=0.0):
    """Reference minimiser of f (+ lam sum a) over a >= 0, sum(a[g]) <= mu[g]."""
    K = len(q)
    bs = K // groups
    mu = np.broadcast_to(np.asarray(mu, float), (groups,))
    cons = []
    for g in range(groups):
        if np.isfinite(mu[g]):
            sel = np.zeros(K)
            sel[g * bs:(g + 1) * bs] = 1
            cons.append({"type": "ineq", "fun": (lambda a, s=sel, m=mu[g]: m - s @ a), "jac": (lambda a, s=sel: -s)})
    r = minimize(lambda a: f(Q, q, a) + lam * a.sum(), np.zeros(K), jac=lambda a: Q @ a - q + lam,
                 bounds=[(0, None)] * K, constraints=cons, method="SLSQP", options=dict(ftol=1e-15, maxiter=2000))
    return np.clip(r.x, 0, None)


def kkt(Q, q, a, mu, groups=1, lam=0.0):
    """Worst KKT violation of a, relative to max(|q|_inf, max Q_kk |a|_inf), found here."""
    K = len(q)
    bs = K // groups
    mu = np.broadcast_to(np.asarray(mu, float), (groups,))
    g = Q @ a - q + lam
    worst = 0.0
    for c in range(groups):
        gc, ac = g[c * bs:(c + 1) * bs], a[c * bs:(c + 1) * bs]
        supp = ac > 0
        theta = 0.0
        if np.isfinite(mu[c]) and ac.sum() >= mu[c] * (1 - 1e-9):
            theta = max(0.0, -0.5 * (gc[supp].min() + gc[supp].max())) if supp.any() else max(0.0, -gc.min())
        r = gc + theta
        worst = max(worst, np.abs(r[supp]).max(initial=0.0), np.maximum(0.0, -r[~supp]).max(initial=0.0))
    scale = max(np.abs(q - lam).max(), np.diag(Q).max() * a.max(initial=0.0), 1e-300)
    return worst / scale


def assert_feasible(a, mu, groups=1):
    assert np.all(np.isfinite(a)) and a.min() >= 0
    bs = len(a) // groups
    mu = np.broadcast_to(np.asarray(mu, float), (groups,))
    for c in range(groups):
        if np.isfinite(mu[c]):
            assert a[c * bs:(c + 1) * bs].sum() <= mu[c] * (1 + 1e-12)


# ------------------------------------------------------------------------------------------
# eq. (10)

@pytest.mark.parametrize("kind", ["uniform", "gauss", "natural"])
def test_matches_slsqp_on_small_problems(rng, kind):
    for _ in range(25):
        K, P = int(rng.integers(2, 13)), int(rng.integers(1, 16))  # K > P and K < P both
        A, y, Q, q = problem(rng, K, P, kind)
        mu = float(rng.uniform(0.05, 3.0))
        a, rep = vitrail.l1ball_gram(Q, q, mu)
        assert rep["info"] == "success"
        assert_feasible(a, mu)
        ref = slsqp(Q, q, mu)
        tol = 1e-8 * max(1.0, abs(f(Q, q, ref)))
        assert f(Q, q, a) <= f(Q, q, ref) + tol
        assert rep["objective"] == pytest.approx(f(Q, q, a), abs=1e-10 * max(1.0, abs(f(Q, q, a))))
        assert kkt(Q, q, a, mu) <= 1e-9


def test_duality_gap_certifies_the_objective(rng):
    for _ in range(20):
        K, P = int(rng.integers(20, 120)), int(rng.integers(5, 40))
        A, y, Q, q = problem(rng, K, P, "uniform")
        mu = float(rng.uniform(0.1, 2.0))
        a, rep = vitrail.l1ball_gram(Q, q, mu)
        g = Q @ a - q
        gap = g @ a + mu * max(0.0, -g.min())  # gap(a) >= f(a) - f*, from its definition
        scale = max(np.abs(q).max(), np.diag(Q).max() * a.max())
        assert gap <= 1e-9 * scale * mu
        assert rep["duality_gap"] == pytest.approx(max(gap, 0.0), abs=1e-12 * scale * mu)
        assert rep["relative_gap"] <= 1e-9
        # f(a) - f(any feasible point) <= gap: no feasible point beats us by more.
        ref = slsqp(Q, q, mu) if K <= 40 else None
        if ref is not None:
            assert f(Q, q, a) - f(Q, q, ref) <= gap + 1e-12 * scale * mu


def test_k_greater_than_p_is_sparse_and_optimal(rng):
    # The compressive regime of section VI-A: K atoms, P < K measurements, Q singular.
    K, P = 300, 20
    A, y, Q, q = problem(rng, K, P, "uniform")
    for mu in (0.05, 0.3, 1.0, 5.0):
        a, rep = vitrail.l1ball_gram(Q, q, mu)
        assert rep["info"] == "success"
        assert_feasible(a, mu)
        assert kkt(Q, q, a, mu) <= 1e-9
        assert rep["nonzeros"] <= P + 1  # a basic solution


def test_codes_inside_the_ball_for_every_light(rng):
    for kind in ("uniform", "gauss", "natural"):
        A, y, Q, q = problem(rng, 64, 12, kind)
        for mu in (0.0, 1e-6, 0.5, 50.0):
            a, rep = vitrail.l1ball_gram(Q, q, mu)
            assert rep["info"] == "success"
            assert_feasible(a, mu)


def test_infinite_mu_is_nnls(rng):
    for K, P in ((15, 30), (40, 12)):
        A, y, Q, q = problem(rng, K, P, "gauss")
        a, rep = vitrail.l1ball_gram(Q, q, np.inf)
        x, _ = vitrail.nnls_gram(Q, q, primal_dual=P > K)
        assert rep["info"] == "success"
        assert f(Q, q, a) == pytest.approx(f(Q, q, x), rel=1e-9, abs=1e-12)
        assert kkt(Q, q, a, np.inf) <= 1e-9
        # A cap above the NNLS mass does not bind: same objective, zero multiplier.
        b, rep2 = vitrail.l1ball_gram(Q, q, 2 * a.sum() + 1)
        assert f(Q, q, b) == pytest.approx(f(Q, q, a), rel=1e-9, abs=1e-12)
        assert rep2["theta"][0] == 0.0


def test_edge_cases_zero_cap_zero_rhs_duplicates(rng):
    A, y, Q, q = problem(rng, 10, 6)
    a, rep = vitrail.l1ball_gram(Q, q, 0.0)
    assert rep["info"] == "success" and np.all(a == 0)
    a, rep = vitrail.l1ball_gram(Q, np.zeros(10), 1.0, start=np.ones(10))
    assert rep["info"] == "success" and np.all(a == 0)
    # Duplicated atoms: the optimum's value is that of the problem without the copies.
    A2 = np.vstack([A, A, A[:3]])
    a2, rep2 = vitrail.l1ball_gram(A2 @ A2.T, A2 @ y, 0.7)
    a1, _ = vitrail.l1ball_gram(Q, q, 0.7)
    assert rep2["info"] == "success"
    assert f(A2 @ A2.T, A2 @ y, a2) == pytest.approx(f(Q, q, a1), rel=1e-10, abs=1e-12)


def test_non_finite_input_is_reported_not_raised(rng):
    A, y, Q, q = problem(rng, 8, 5)
    bad = q.copy()
    bad[2] = np.nan
    a, rep = vitrail.l1ball_gram(Q, bad, 1.0)
    assert rep["info"] == "invalid-input" and np.all(a == 0)
    Qb = Q.copy()
    Qb[1, 3] = np.inf
    a, rep = vitrail.l1ball_gram(Qb, q, 1.0)
    assert rep["info"] == "invalid-input" and np.all(a == 0)
    a, rep = vitrail.l1ball_gram(Q, q, np.nan)
    assert rep["info"] == "invalid-input"


def test_misuse_raises():
    Q = np.eye(4)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(np.eye(4)[:3], np.ones(4), 1.0)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(Q, np.ones(5), 1.0)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(Q, np.ones(4), -1.0)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(Q, np.ones(4), 1.0, groups=3)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(Q, np.ones(4), [1.0, 2.0, 3.0], groups=2)
    with pytest.raises(ValueError):
        vitrail.nn_lasso_gram(Q, np.ones(4), -0.1)
    with pytest.raises(ValueError):
        vitrail.l1ball_gram(Q, np.ones(4), 1.0, start=np.ones(3))
    s = vitrail.L1BallSolver()
    s.set_dictionary(np.ones((5, 3)))
    with pytest.raises(ValueError):
        s.solve(np.ones(5), 1.0)  # no window yet


def test_warm_start_gives_the_same_answer(rng):
    K, P = 60, 25
    A, y, Q, q = problem(rng, K, P, "uniform")
    mu = 0.6
    cold, rep = vitrail.l1ball_gram(Q, q, mu)
    for start in (cold, np.clip(cold + 0.05 * rng.standard_normal(K), 0, None), rng.random(K) * 3,
                  -np.ones(K)):
        a, r = vitrail.l1ball_gram(Q, q, mu, start=start)
        assert r["info"] == "success"
        assert_feasible(a, mu)
        assert f(Q, q, a) == pytest.approx(f(Q, q, cold), rel=1e-10, abs=1e-12)
    a, r = vitrail.l1ball_gram(Q, q, mu, start=cold)
    assert r["iterations"] <= 2
    # A neighbour's code: the next pixel's problem started from this one's solution.
    q2 = q * (1 + 0.01 * rng.standard_normal(K))
    ref, _ = vitrail.l1ball_gram(Q, q2, mu)
    b, r = vitrail.l1ball_gram(Q, q2, mu, start=cold)
    assert f(Q, q2, b) == pytest.approx(f(Q, q2, ref), rel=1e-10, abs=1e-12)


def test_batch_and_chain_match_single_solves(rng):
    K, P, n = 50, 20, 7
    A = rng.random((K, P))
    Y = rng.random((P, n))
    Q, q = A @ A.T, A @ Y
    alpha, rep = vitrail.l1ball_gram(Q, q, 0.8)
    assert alpha.shape == (K, n) and len(rep["info"]) == n
    chained, rep_c = vitrail.l1ball_gram(Q, q, 0.8, chain=True)
    for j in range(n):
        a, _ = vitrail.l1ball_gram(Q, q[:, j], 0.8)
        # The same problem solved in a batch and alone: equal to rounding (the batch reuses the
        # solver's buffers; on some BLAS kernels Q itself differs by an ulp from run to run).
        np.testing.assert_allclose(alpha[:, j], a, rtol=1e-12, atol=1e-15)
        assert f(Q, q[:, j], chained[:, j]) == pytest.approx(f(Q, q[:, j], a), rel=1e-10, abs=1e-12)
    assert rep["objective"].shape == (n,)


def test_reusable_solver_repeated_compute_and_solve(rng):
    s = vitrail.L1BallSolver(tolerance=1e-11)
    for K, P, groups in ((12, 5, 1), (30, 8, 3), (12, 20, 2), (12, 5, 1)):
        A, y, Q, q = problem(rng, K, P)
        s.compute(Q, groups)
        for _ in range(2):
            a, rep = s.solve(q, 0.5)
        b, _ = vitrail.l1ball_gram(Q, q, 0.5, groups=groups, tolerance=1e-11)
        np.testing.assert_array_equal(a, b)
        assert s.size == K and s.groups == groups


def test_design_matrix_form(rng):
    A, y, Q, q = problem(rng, 30, 12)
    a, rep = vitrail.l1ball(A.T, y, 0.4)  # (P, K): columns are the atoms' responses
    b, _ = vitrail.l1ball_gram(Q, q, 0.4)
    assert f(Q, q, a) == pytest.approx(f(Q, q, b), rel=1e-10, abs=1e-12)
    resid = np.linalg.norm(A.T @ a - y)
    assert 0.5 * resid**2 == pytest.approx(rep["objective"] + 0.5 * y @ y, rel=1e-9)


# ------------------------------------------------------------------------------------------
# penalised form

def test_penalised_matches_sklearn_lasso(rng):
    from sklearn.linear_model import Lasso

    for K, P in ((10, 40), (25, 25), (60, 15)):
        A, y, Q, q = problem(rng, K, P, "gauss")
        X = A.T  # (n_samples = P, n_features = K)
        for alpha in (0.01, 0.05, 0.2):
            lam = alpha * P  # sklearn: 1/(2n)||y - Xw||^2 + alpha ||w||_1
            a, rep = vitrail.nn_lasso_gram(Q, q, lam)
            assert rep["info"] == "success"
            sk = Lasso(alpha=alpha, positive=True, fit_intercept=False, tol=1e-12, max_iter=200000).fit(X, y).coef_
            ours, theirs = f(Q, q, a) + lam * a.sum(), f(Q, q, sk) + lam * sk.sum()
            assert ours <= theirs + 1e-9 * max(1.0, abs(theirs))
            assert ours == pytest.approx(theirs, rel=1e-6, abs=1e-9)
            if P > K:  # strictly convex: the minimiser is unique
                np.testing.assert_allclose(a, sk, atol=1e-5 * max(1.0, np.abs(sk).max()))
            g = Q @ a - q + lam
            assert np.all(g >= -1e-9 * max(1, np.abs(q).max())) and np.all(np.abs(g[a > 0]) <= 1e-9 * max(1, np.abs(q).max()))
            assert rep["objective"] == pytest.approx(ours, rel=1e-10, abs=1e-12)


def test_penalised_solution_solves_the_capped_problem_at_its_mass(rng):
    A, y, Q, q = problem(rng, 40, 15)
    a, _ = vitrail.nn_lasso_gram(Q, q, 0.2 * np.abs(q).max())
    b, _ = vitrail.l1ball_gram(Q, q, a.sum())
    assert f(Q, q, b) == pytest.approx(f(Q, q, a), rel=1e-9, abs=1e-12)


# ------------------------------------------------------------------------------------------
# eq. (12): three blocks, one cap each

def test_group_caps_match_slsqp(rng):
    for t in range(15):
        groups, bs, P = 3, int(rng.integers(2, 5)), int(rng.integers(2, 12))
        K = groups * bs
        A, y, Q, q = problem(rng, K, P, "uniform")
        if t % 3 == 0:  # nearly grey light: the three blocks almost duplicate each other
            A = np.vstack([A[:bs]] * 3) * (1 + 0.01 * np.arange(3).repeat(bs))[:, None]
            Q, q = A @ A.T, A @ y
        mu = rng.uniform(0.05, 1.5, groups)
        a, rep = vitrail.l1ball_gram(Q, q, mu, groups=groups)
        assert rep["info"] == "success"
        assert_feasible(a, mu, groups)
        ref = slsqp(Q, q, mu, groups)
        assert f(Q, q, a) <= f(Q, q, ref) + 1e-8 * max(1.0, abs(f(Q, q, ref)))
        assert kkt(Q, q, a, mu, groups) <= 1e-9
        assert len(rep["theta"]) == groups


def test_group_caps_with_an_infinite_and_a_zero_cap(rng):
    A, y, Q, q = problem(rng, 12, 6)
    mu = [np.inf, 0.0, 0.3]
    a, rep = vitrail.l1ball_gram(Q, q, mu, groups=3)
    assert rep["info"] == "success"
    assert np.all(a[4:8] == 0)
    ref = slsqp(Q, q, [1e6, 0.0, 0.3], 3)
    assert f(Q, q, a) <= f(Q, q, ref) + 1e-8


# ------------------------------------------------------------------------------------------
# factored (lazy-column) mode

@pytest.mark.parametrize("groups", [1, 3])
def test_factored_mode_matches_the_gram(rng, groups):
    Kd, nu, P = 80, 9, 12
    D = rng.random((Kd, nu))
    L = rng.random((groups * nu, P))  # stacked window illumination (eq. 12 when groups = 3)
    G = L @ L.T
    A = np.vstack([D @ L[c * nu:(c + 1) * nu] for c in range(groups)])  # (groups Kd, P)
    Y = rng.random((P, 6))
    q = A @ Y
    Qf = vitrail.factored_gram(D, G, groups)
    np.testing.assert_allclose(Qf, A @ A.T, rtol=1e-12, atol=1e-12 * np.abs(Qf).max())
    a, rep = vitrail.l1ball_factored(D, G, q, 0.5, groups=groups)
    b, _ = vitrail.l1ball_gram(Qf, q, 0.5, groups=groups)
    np.testing.assert_array_equal(a, b)  # same column kernel: same bits
    c, _ = vitrail.l1ball_gram(A @ A.T, q, 0.5, groups=groups)
    for j in range(q.shape[1]):
        assert f(Qf, q[:, j], c[:, j]) == pytest.approx(f(Qf, q[:, j], a[:, j]), rel=1e-10, abs=1e-12)
    assert rep["columns_formed"] <= groups * Kd
    assert all(i == "success" for i in rep["info"])


def test_factored_solver_reused_across_windows(rng):
    Kd, nu, P = 120, 16, 30
    D = rng.random((Kd, nu))
    s = vitrail.L1BallSolver()
    s.set_dictionary(D)
    for _ in range(4):
        L = rng.random((nu, P))
        G = L @ L.T
        s.compute_window(G)
        q = D @ (L @ rng.random((P, 3)))
        a, rep = s.solve(q, 1.0, chain=True)
        b, _ = vitrail.l1ball_gram(vitrail.factored_gram(D, G), q, 1.0, chain=True)
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------------------------------
# SPAMS (the paper's era solver), objective comparison

def test_not_worse_than_spams(rng):
    spams = pytest.importorskip("spams")
    for kind in ("uniform", "natural"):
        K, P, n = 64, 20, 10
        A, _, Q, _ = problem(rng, K, P, kind)
        Y = rng.random((P, n))
        q = A @ Y
        mu = 0.5
        ours, rep = vitrail.l1ball_gram(Q, q, mu)
        sp = spams.lasso(np.asfortranarray(Y), Q=np.asfortranarray(Q), q=np.asfortranarray(q), lambda1=mu,
                         mode=0, pos=True, numThreads=1).toarray()
        for j in range(n):
            fo = f(Q, q[:, j], ours[:, j])
            # SPAMS may leave the ball under ill-conditioned light; compare only where it is feasible.
            if sp[:, j].sum() <= mu * (1 + 1e-9) and sp[:, j].min() >= 0:
                assert fo <= f(Q, q[:, j], sp[:, j]) + 1e-9 * max(1.0, abs(fo))
