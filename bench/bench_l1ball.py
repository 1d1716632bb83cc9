#!/usr/bin/env python3
"""Benchmark of the per-pixel solver of eq. (10) against SPAMS, side by side in one run.

Problems look like the recovery's: a 9x9 window (nu = 81), a non-negative dictionary of K
compact atoms of unit mass, P illuminations, pixels whose LTF is a sparse non-negative
combination of atoms (plus 1% noise), mu = 1.1 x the true code's l1 norm. Two kinds of light:
"gaussian" (controlled random patterns) and "natural" (smooth, slowly varying, ill-conditioned).

Scenarios, each timed single-threaded for ours and for SPAMS (numThreads=1):
  shared  one window shared by a batch of pixels: ours with an explicit Q, ours factored
          (Q never formed, columns cached across the batch), SPAMS lasso mode 0 on (Q, q);
          Q's formation (K^2 nu) is reported separately.
  windows the recovery's pattern: many windows, each shared by a few pixel-channels (here 6),
          warm-started from the previous pixel: ours factored per window vs SPAMS, which
          needs Q per window (its formation counted).

Objectives are compared on the same problems (f = 1/2 a'Qa - q'a), with SPAMS's constraint
violation. Usage: bench/bench_l1ball.py [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import vitrail

try:
    import spams
except ImportError:  # pragma: no cover
    spams = None

NU_SIDE = 9
NU = NU_SIDE * NU_SIDE


def dictionary(K, rng):
    """K non-negative atoms (K, nu): anisotropic blobs with texture, unit mass."""
    yy, xx = np.mgrid[0:NU_SIDE, 0:NU_SIDE] - (NU_SIDE - 1) / 2
    D = np.empty((K, NU))
    for k in range(K):
        cx, cy = rng.uniform(-2, 2, 2)
        sx, sy = rng.uniform(0.6, 2.5, 2)
        th = rng.uniform(0, np.pi)
        u = (xx - cx) * np.cos(th) + (yy - cy) * np.sin(th)
        v = -(xx - cx) * np.sin(th) + (yy - cy) * np.cos(th)
        a = np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2)) * (1 + 0.3 * rng.random((NU_SIDE, NU_SIDE)))
        D[k] = (a / a.sum()).ravel()
    return D


def light(P, kind, rng):
    """Window illumination L_n (nu, P)."""
    if kind == "gaussian":
        return np.abs(rng.standard_normal((NU, P)))
    # Natural: a few smooth spatial modes with slowly varying positive weights, plus noise.
    yy, xx = np.mgrid[0:NU_SIDE, 0:NU_SIDE] / NU_SIDE
    modes = np.stack([np.ones_like(xx), xx, yy, xx * yy, np.cos(np.pi * xx)]).reshape(5, NU)
    t = np.linspace(0, 1, P)
    w = np.stack([1 + 0.5 * np.sin(2 * np.pi * (f * t + rng.random())) for f in (0.5, 1, 1.5, 2, 3)])
    w *= np.array([1.0, 0.3, 0.3, 0.1, 0.1])[:, None]
    return np.abs(modes.T @ w) + 0.01 * rng.random((NU, P))


def pixels(D, Ln, n, rng, s_true=(3, 8)):
    """n observations y (P, n) from sparse codes, and mu per pixel."""
    K = D.shape[0]
    Y = np.empty((Ln.shape[1], n))
    mus = np.empty(n)
    for j in range(n):
        s = rng.integers(s_true[0], s_true[1] + 1)
        a = np.zeros(K)
        a[rng.choice(K, s, replace=False)] = rng.uniform(0.1, 1.0, s)
        y = (a @ D) @ Ln
        Y[:, j] = y * (1 + 0.01 * rng.standard_normal(y.shape))
        mus[j] = 1.1 * a.sum()
    return Y, mus


def objectives(Q, q, A):
    return 0.5 * np.einsum("ij,ij->j", A, Q @ A) - np.einsum("ij,ij->j", q, A)


def spams_solve(Y, Q, q, mu):
    """SPAMS lasso mode 0 (||a||_1 <= mu, a >= 0) on the Gram; one mu for the batch."""
    return spams.lasso(np.asfortranarray(Y), Q=np.asfortranarray(Q), q=np.asfortranarray(q), lambda1=float(mu),
                       mode=0, pos=True, numThreads=1).toarray()


def timed(fn, repeat=3):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def compare(name, f_ours, f_ref):
    """One line of objective comparison: ref - ours relative to |ours| (>0: ours better)."""
    rel = (f_ref - f_ours) / np.maximum(np.abs(f_ours), 1e-300)
    return (f"{name}: mean rel diff {np.mean(rel):+.2e}, ours better by >1e-6 on {np.sum(rel > 1e-6)}/{len(rel)},"
            f" worse by >1e-6 on {np.sum(rel < -1e-6)}")


def shared(K, P, kind, n, rng):
    D = dictionary(K, rng)
    Ln = light(P, kind, rng)
    G = Ln @ Ln.T
    Y, mus = pixels(D, Ln, n, rng)
    mu = float(np.median(mus))  # SPAMS takes one lambda1 per call: use one mu for the batch
    A = D @ Ln  # (K, P)
    t_q, Q = timed(lambda: D @ G @ D.T, repeat=1)
    q = A @ Y
    s = vitrail.L1BallSolver()
    s.compute(Q)
    t_ours, (a_ours, rep) = timed(lambda: s.solve(q, mu))
    f = vitrail.L1BallSolver()
    f.set_dictionary(D)

    def run_factored():
        f.compute_window(G)
        return f.solve(q, mu)

    t_fact, (a_fact, rep_f) = timed(run_factored)
    f_ours = objectives(Q, q, a_ours)
    ok = np.mean(np.array(rep["info"]) == "success")
    line = (f"K={K:5d} P={P:4d} {kind:8s} n={n}: s={np.mean(rep['nonzeros']):5.1f} success={ok:.2f} "
            f"| ours-Q {n / t_ours:9.0f}/s | ours-factored {n / t_fact:9.0f}/s "
            f"(cols {f.columns_formed}) | Q formation {t_q * 1e3:6.1f} ms")
    if spams is not None:
        t_sp, a_sp = timed(lambda: spams_solve(Y, Q, q, mu))
        f_sp = objectives(Q, q, a_sp)
        viol = max(0.0, float(np.max(a_sp.sum(0) - mu)), float(-a_sp.min()))
        line += (f" | SPAMS {n / t_sp:9.0f}/s | speed ours-Q/SPAMS {t_sp / t_ours:5.2f}x, "
                 f"factored/SPAMS {t_sp / t_fact:5.2f}x\n      " + compare("objective SPAMS vs ours", f_ours, f_sp) +
                 f"; SPAMS max constraint violation {viol:.1e}")
    line += f"\n      factored == explicit Q (max |diff|): {np.max(np.abs(a_fact - a_ours)):.1e}"
    return line


def windows(K, P, kind, W, per, rng):
    """W windows, `per` pixel-channels each, warm-started in sequence (the recovery's pattern)."""
    D = dictionary(K, rng)
    data = []
    for _ in range(W):
        Ln = light(P, kind, rng)
        Y, mus = pixels(D, Ln, per, rng)
        data.append((Ln, Ln @ Ln.T, Y, float(np.median(mus))))
    f = vitrail.L1BallSolver()
    f.set_dictionary(D)
    alphas = []

    def ours():
        alphas.clear()
        for Ln, G, Y, mu in data:
            f.compute_window(G)
            q = D @ (Ln @ Y)
            a, _ = f.solve(q, mu, chain=True)
            alphas.append(a)

    t_ours, _ = timed(ours, repeat=2)
    n = W * per
    line = f"K={K:5d} P={P:4d} {kind:8s} {W} windows x {per}: ours-factored {n / t_ours:9.0f}/s"
    if spams is not None:
        res = []

        def ref():
            res.clear()
            for Ln, G, Y, mu in data:
                Q = D @ G @ D.T
                q = D @ (Ln @ Y)
                res.append(spams_solve(Y, Q, q, mu))

        t_sp, _ = timed(ref, repeat=1)
        f_o = np.concatenate([objectives(D @ G @ D.T, D @ (Ln @ Y), a) for (Ln, G, Y, mu), a in zip(data, alphas)])
        f_s = np.concatenate([objectives(D @ G @ D.T, D @ (Ln @ Y), a) for (Ln, G, Y, mu), a in zip(data, res)])
        line += (f" | SPAMS (+Q per window) {n / t_sp:9.0f}/s | ratio {t_sp / t_ours:6.2f}x\n      " +
                 compare("objective SPAMS vs ours", f_o, f_s))
    return line


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller batches")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(2024)
    n = 64 if args.quick else 256
    print(f"vitrail {vitrail.__version__ if hasattr(vitrail, '__version__') else ''}; "
          f"SPAMS {'present' if spams is not None else 'absent'}; single thread; nu={NU}")
    print("== shared window (one Q, a batch of pixels) ==")
    for K in (256, 1024):
        for P in (25, 105, 138):
            for kind in ("gaussian", "natural"):
                print(shared(K, P, kind, n, rng), flush=True)
    print("== many windows, 6 pixel-channels each, warm-started ==")
    for K in (256, 1024):
        for P in (25, 138):
            for kind in ("gaussian", "natural"):
                print(windows(K, P, kind, 8 if args.quick else 24, 6, rng), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
