"""vitrail.nnls / vitrail.nnls_gram against scipy.optimize.nnls and the KKT conditions.

scipy's NNLS algorithm changed across releases (and some releases return sub-optimal points on
under-determined problems), so scipy is used only through its objective value: ours must be no
worse than scipy's up to a small tolerance, and ours must satisfy the KKT conditions, which by
convexity proves optimality on its own.

Stated tolerances (relative to the problem's scale
s = max(||A'y||_inf, max_i (A'A)_ii ||x||_inf), the solver's own yardstick):
  KKT:       x >= 0 exactly;  g = A'(Ax - y) >= -KKT_TOL s;  |g_i| <= KKT_TOL s where x_i > 0
  objective: f(x) <= f(x_scipy) + OBJ_RTOL f(x_scipy) + OBJ_ATOL ||y||^2
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

import vitrail

KKT_TOL = 1e-10  # what "success" promises (nnls.h): the default tolerance itself
OBJ_RTOL = 1e-8
OBJ_ATOL = 1e-12


def objective(A, y, x):
    r = A @ x - y
    return 0.5 * float(r @ r)


def kkt_violation(G, b, x):
    """Largest relative KKT violation of x for min 1/2 x'Gx - b'x, x >= 0."""
    g = G @ x - b
    scale = max(np.abs(b).max(initial=0.0), np.abs(np.diag(G)).max(initial=0.0) * np.abs(x).max(initial=0.0), 1e-300)
    viol = np.maximum(0.0, -g)
    viol = np.where(x > 0, np.abs(g), viol)
    return float(viol.max(initial=0.0)) / scale


def assert_kkt(A, y, x, tol=KKT_TOL):
    assert x.shape == (A.shape[1],)
    assert np.all(np.isfinite(x))
    assert np.all(x >= 0), f"negative entries: {x[x < 0]}"
    v = kkt_violation(A.T @ A, A.T @ y, x)
    assert v <= tol, f"KKT violation {v:.3e} > {tol:.1e}"


def scipy_objective(A, y):
    xs, _ = scipy.optimize.nnls(A, y, maxiter=50 * A.shape[1])
    return objective(A, y, xs)


def assert_objective_no_worse(A, y, x):
    f, fs = objective(A, y, x), scipy_objective(A, y)
    tol = OBJ_RTOL * fs + OBJ_ATOL * float(y @ y) + 1e-300
    assert f <= fs + tol, f"objective {f!r} worse than scipy's {fs!r} by {f - fs:.3e} (tol {tol:.1e})"


def make_problem(kind, rng):
    """(A, y) of one of the problem families."""
    if kind == "over":
        A = rng.standard_normal((105, 81))
        return A, rng.standard_normal(105)
    if kind == "square":
        A = rng.standard_normal((81, 81))
        return A, rng.standard_normal(81)
    if kind == "under":
        A = rng.standard_normal((40, 81))
        return A, rng.standard_normal(40)
    if kind == "duplicated":
        # Rank 20 with 33 columns: exact duplicates and scaled duplicates.
        B = rng.standard_normal((60, 20))
        A = np.hstack([B, B[:, :10], 2.0 * B[:, 5:8]])
        return A, rng.standard_normal(60)
    if kind == "zero-rhs":
        return rng.standard_normal((50, 30)), np.zeros(50)
    if kind == "all-negative":
        # The unconstrained solution is entirely negative.
        A = rng.standard_normal((50, 30))
        return A, -A @ rng.uniform(0.5, 1.0, 30)
    if kind == "ill-conditioned":
        U, _ = np.linalg.qr(rng.standard_normal((105, 81)))
        V, _ = np.linalg.qr(rng.standard_normal((81, 81)))
        return U @ np.diag(np.logspace(0, -6, 81)) @ V.T, rng.standard_normal(105)
    if kind == "nonnegative-light":
        # Like eq. (7) under projector patterns: non-negative A, sparse non-negative truth, noise.
        A = rng.uniform(0.0, 1.0, (105, 81))
        x0 = rng.uniform(0.0, 1.0, 81) * (rng.random(81) < 0.5)
        return A, A @ x0 + 0.01 * rng.standard_normal(105)
    raise ValueError(kind)


KINDS = ["over", "square", "under", "duplicated", "zero-rhs", "all-negative", "ill-conditioned",
         "nonnegative-light"]
SEEDS = range(6)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", KINDS)
def test_nnls_kkt_and_objective_vs_scipy(kind, seed):
    A, y = make_problem(kind, np.random.default_rng(1000 * seed + KINDS.index(kind)))
    x, report = vitrail.nnls(A, y)
    assert report["info"] == "success"
    assert_kkt(A, y, x)
    assert_objective_no_worse(A, y, x)
    # The report's own KKT measure agrees with ours.
    assert report["kkt_violation"] <= KKT_TOL
    assert report["kkt_violation"] == pytest.approx(kkt_violation(A.T @ A, A.T @ y, x), rel=1e-3, abs=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", KINDS)
def test_nnls_gram_kkt_and_objective_vs_scipy(kind, seed):
    A, y = make_problem(kind, np.random.default_rng(1000 * seed + KINDS.index(kind)))
    G, b = A.T @ A, A.T @ y
    x, report = vitrail.nnls_gram(G, b)
    assert report["info"] == "success"
    assert set(report) >= {"info", "iterations", "kkt_violation", "fallback"}
    assert_kkt(A, y, x)
    assert_objective_no_worse(A, y, x)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", ["over", "under", "duplicated", "ill-conditioned", "nonnegative-light"])
def test_nnls_gram_variants_reach_the_same_objective(kind, seed):
    rng = np.random.default_rng(77 + seed)
    A, y = make_problem(kind, rng)
    G, b = A.T @ A, A.T @ y
    x0, r0 = vitrail.nnls_gram(G, b)
    f0 = objective(A, y, x0)
    tol = 1e-9 * max(f0, 1e-300) + OBJ_ATOL * float(y @ y)
    starts = {
        "optimum": x0,
        "random-positive": rng.uniform(0.0, 2.0, A.shape[1]),
        "sparse": rng.uniform(0.0, 1.0, A.shape[1]) * (rng.random(A.shape[1]) < 0.2),
        "zeros": np.zeros(A.shape[1]),
        "mixed-signs": rng.standard_normal(A.shape[1]),
    }
    for name, start in starts.items():
        for pd in (True, False):
            x, rep = vitrail.nnls_gram(G, b, start=start, primal_dual=pd)
            assert rep["info"] == "success", (name, pd)
            assert np.all(x >= 0), (name, pd)
            assert abs(objective(A, y, x) - f0) <= tol, (name, pd, objective(A, y, x), f0)
            assert kkt_violation(G, b, x) <= KKT_TOL, (name, pd)
    # primal_dual=False without a start is plain Lawson-Hanson from zero.
    x, rep = vitrail.nnls_gram(G, b, primal_dual=False)
    assert rep["info"] == "success" and not rep["fallback"]
    assert abs(objective(A, y, x) - f0) <= tol


def test_warm_start_from_the_optimum_is_cheap():
    rng = np.random.default_rng(5)
    A, y = make_problem("over", rng)
    G, b = A.T @ A, A.T @ y
    x0, r0 = vitrail.nnls_gram(G, b)
    x1, r1 = vitrail.nnls_gram(G, b, start=x0)
    assert r1["iterations"] == 1  # the optimal free set is confirmed by one factorisation
    assert not r1["fallback"]
    np.testing.assert_allclose(x1, x0, rtol=1e-10, atol=1e-12)


def test_start_is_not_modified():
    rng = np.random.default_rng(6)
    A, y = make_problem("over", rng)
    start = rng.uniform(0, 1, 81)
    keep = start.copy()
    vitrail.nnls_gram(A.T @ A, A.T @ y, start=start)
    np.testing.assert_array_equal(start, keep)


def test_exact_recovery_of_a_nonnegative_solution():
    rng = np.random.default_rng(11)
    A = rng.standard_normal((105, 81))
    x_true = rng.uniform(0.0, 1.0, 81) * (rng.random(81) < 0.6)
    x, rep = vitrail.nnls(A, A @ x_true)
    assert rep["info"] == "success"
    np.testing.assert_allclose(x, x_true, atol=1e-10)
    assert np.all(x[x_true == 0] <= 1e-10)


def test_orthogonal_columns_give_clipped_projection():
    # With orthonormal columns, NNLS is max(0, A'y) exactly: an independent closed form.
    rng = np.random.default_rng(12)
    Q, _ = np.linalg.qr(rng.standard_normal((60, 25)))
    y = rng.standard_normal(60)
    x, rep = vitrail.nnls(Q, y)
    np.testing.assert_allclose(x, np.maximum(0.0, Q.T @ y), atol=1e-12)
    # All-negative projection: the solution is exactly zero.
    x, rep = vitrail.nnls(Q, -Q @ rng.uniform(0.5, 1.0, 25))
    assert rep["info"] == "success"
    np.testing.assert_array_equal(x, np.zeros(25))


def test_zero_rhs_gives_zero():
    rng = np.random.default_rng(13)
    for shape in [(50, 30), (30, 50)]:
        x, rep = vitrail.nnls(rng.standard_normal(shape), np.zeros(shape[0]))
        assert rep["info"] == "success"
        np.testing.assert_array_equal(x, 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_underdetermined_solution_is_sparse(seed):
    # Lawson-Hanson from zero returns a basic solution: at most (rows) non-zeros.
    rng = np.random.default_rng(300 + seed)
    A = rng.uniform(0.0, 1.0, (40, 81))
    x_true = rng.uniform(0.0, 1.0, 81)
    x, rep = vitrail.nnls(A, A @ x_true)
    assert rep["info"] == "success"
    assert np.count_nonzero(x) <= 40
    # A non-negative exact solution exists, so the minimum is (numerically) zero.
    assert objective(A, A @ x_true, x) <= 1e-16 * float(np.sum((A @ x_true) ** 2))


def test_one_variable_closed_form():
    for a, y in [(2.0, 3.0), (2.0, -3.0), (0.5, 0.0)]:
        x, rep = vitrail.nnls(np.array([[a], [a]]), np.array([y, y]))
        assert rep["info"] == "success"
        assert x[0] == pytest.approx(max(0.0, y / a), rel=1e-10, abs=0)


def test_empty_problem():
    x, rep = vitrail.nnls_gram(np.zeros((0, 0)), np.zeros(0))
    assert x.shape == (0,) and rep["info"] == "success"


@pytest.mark.parametrize("where", ["y-nan", "y-inf", "A-nan"])
def test_non_finite_input_is_reported_and_zeroed(where):
    rng = np.random.default_rng(14)
    A, y = rng.standard_normal((20, 10)), rng.standard_normal(20)
    if where == "y-nan":
        y[3] = np.nan
    elif where == "y-inf":
        y[0] = np.inf
    else:
        A[2, 4] = np.nan
    x, rep = vitrail.nnls(A, y)
    assert rep["info"] == "invalid-input"
    np.testing.assert_array_equal(x, np.zeros(10))
    G = A.T @ A
    x, rep = vitrail.nnls_gram(G, A.T @ y, start=np.ones(10))
    assert rep["info"] == "invalid-input"
    np.testing.assert_array_equal(x, np.zeros(10))


def test_iteration_report_counts_factorisations():
    rng = np.random.default_rng(15)
    A, y = make_problem("nonnegative-light", rng)
    x, rep = vitrail.nnls_gram(A.T @ A, A.T @ y, primal_dual=False)
    # Lawson-Hanson from zero factorises at least once per non-zero it brings in.
    assert rep["iterations"] >= np.count_nonzero(x)


def test_shape_errors_name_the_sizes():
    with pytest.raises(ValueError, match=r"5 rows.*length 4"):
        vitrail.nnls(np.ones((5, 3)), np.ones(4))
    with pytest.raises(ValueError, match=r"3x4"):
        vitrail.nnls_gram(np.ones((3, 4)), np.ones(3))
    with pytest.raises(ValueError, match=r"b 2"):
        vitrail.nnls_gram(np.eye(3), np.ones(2))
    with pytest.raises(ValueError, match=r"start must have length 3"):
        vitrail.nnls_gram(np.eye(3), np.ones(3), start=np.ones(2))


@pytest.mark.parametrize("seed", SEEDS)
def test_underdetermined_warm_started_gram_solution_is_basic(seed):
    # nnls.h: with primal_dual=False, Lawson-Hanson returns a basic minimiser (at most rank(G)
    # non-zeros), whatever start it is given; the objective is the cold one.
    rng = np.random.default_rng(400 + seed)
    for trial in range(50):
        P = 1 + trial % 4
        Ln = rng.standard_normal((9, P))  # 9 variables (window cells) x P frames
        y = rng.standard_normal(P)
        G, b = Ln @ Ln.T, Ln @ y
        xc, _ = vitrail.nnls_gram(G, b, primal_dual=False)
        start = np.zeros(9)
        start[rng.choice(9, P, replace=False)] = rng.uniform(0.1, 1.0, P)
        x, rep = vitrail.nnls_gram(G, b, start=start, primal_dual=False)
        assert rep["info"] == "success"
        assert np.count_nonzero(x) <= P, (trial, x)
        assert abs(objective(Ln.T, y, x) - objective(Ln.T, y, xc)) <= 1e-12 * (1 + float(y @ y))


# ---- honesty of the status on ill-conditioned problems (cond(A) 1e6..1e8, as natural light
# gives): "success" if and only if the KKT conditions hold to the requested tolerance.

def near_rank_deficient(seed, rank, eps, noise, P=60, n=20):
    """Non-negative A = (rank-`rank` non-negative product) + eps * uniform noise: columns that
    are nearly parallel, like L_n's rows under smooth natural light. cond(A) ~ 1/eps."""
    rng = np.random.default_rng(seed)
    A = rng.random((P, rank)) @ rng.random((rank, n)) + eps * rng.random((P, n))
    x0 = np.maximum(rng.standard_normal(n), 0.0)
    return A, A @ x0 + noise * rng.standard_normal(P)


def test_ill_conditioned_success_meets_the_tolerance():
    # cond(A) = 8e7 (cond(G) ~ 1e16). The old solver returned "success" here with a KKT
    # violation of 2.0e-8, 200x the tolerance, from its Lawson-Hanson fallback.
    A, y = near_rank_deficient(37, rank=1, eps=1e-7, noise=1.0)
    assert np.linalg.cond(A) > 5e7
    x, report = vitrail.nnls(A, y)
    v = kkt_violation(A.T @ A, A.T @ y, x)
    assert report["info"] == "success", report
    assert v <= KKT_TOL * (1 + 1e-3), f"KKT violation {v:.3e}"
    assert report["kkt_violation"] == pytest.approx(v, rel=1e-3, abs=1e-15)
    assert np.all(x >= 0)
    # Gram form squares the condition number, so parity with scipy (QR on A itself) holds
    # only to ~eps * cond(A)^2 relative to ||y||^2, not to OBJ_ATOL.
    assert objective(A, y, x) <= scipy_objective(A, y) + 1e-9 * float(y @ y)


def test_ill_conditioned_family_status_is_honest():
    # 90 problems with cond(A) from 1e5 to 1e8. Before the fix many were "no-convergence" and
    # some "success" had KKT errors far above tolerance: every status must now match the KKT
    # check done here, and double precision allows the tolerance on all of them.
    statuses = []
    for seed in range(10):
        for rank in (1, 3, 5):
            for eps in (1e-5, 1e-6, 1e-7):
                A, y = near_rank_deficient(seed, rank, eps, noise=1.0 if seed % 2 else 0.01)
                x, report = vitrail.nnls(A, y)
                v = kkt_violation(A.T @ A, A.T @ y, x)
                assert np.all(np.isfinite(x)) and np.all(x >= 0)
                ok = report["info"] == "success"
                assert ok == (v <= KKT_TOL * (1 + 1e-3)), (seed, rank, eps, report, v)
                statuses.append(report["info"])
    assert statuses.count("success") == len(statuses), {s: statuses.count(s) for s in set(statuses)}


@pytest.mark.parametrize("primal_dual", [True, False])
def test_unreachable_tolerance_is_reported_not_hidden(primal_dual):
    # A KKT tolerance of 1e-20 is below what the gradient's own rounding allows (~n eps): no
    # double-precision point meets it. The old solver reported "success" (it accepted 1e3 x tol
    # plus 1e-12). The status must say no, with the achieved value, on the best point found.
    A, y = make_problem("nonnegative-light", np.random.default_rng(5))
    G, b = A.T @ A, A.T @ y
    x_ref, r_ref = vitrail.nnls_gram(G, b)
    assert r_ref["info"] == "success"
    x, report = vitrail.nnls_gram(G, b, tolerance=1e-20, primal_dual=primal_dual)
    assert report["info"] in ("no-convergence", "numerical-issue")
    v = kkt_violation(G, b, x)
    assert report["kkt_violation"] == pytest.approx(v, rel=1e-3, abs=A.shape[1] * 1e-16)  # both rounded
    assert 1e-20 < v <= KKT_TOL
    assert np.all(x >= 0)
    assert objective(A, y, x) <= objective(A, y, x_ref) * (1 + 1e-12) + OBJ_ATOL * float(y @ y)
