#!/usr/bin/env python3
"""Benchmark of eq. (7): VITRAIL's recovery beside a per-pixel scipy.optimize.nnls loop on the
same problems, in the same run. Prints both throughputs (pixel-channels per second), their
ratio, and the objective values of both on the pixel-channels scipy solved.

    .venv/bin/python bench/bench_nnls.py                 # 128² camera / 64² light / 9×9 / P = 105
    .venv/bin/python bench/bench_nnls.py --camera 64 --light 32 --samples 300

These machines are shared and noisy: quote the ratio and medians, not absolute times.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
import scipy
import scipy.optimize

import vitrail
import vitrail.simulate as sim


def window_matrix(g: vitrail.BandGeometry, L: np.ndarray, x: int, y: int, c: int):
    """L_n (cells on the plane × P) for camera pixel (x, y), built independently in numpy."""
    w = g.window
    h = w // 2
    ax, ay = g.anchor(x, y)
    Wl, Hl = g.light_size
    rows, cells = [], []
    for i in range(w):
        for j in range(w):
            u, v = ax - h + j, ay - h + i
            if 0 <= u < Wl and 0 <= v < Hl:
                rows.append(L[:, v, u, c if L.shape[3] > 1 else 0])
                cells.append(i * w + j)
    return np.array(rows, dtype=np.float64), cells


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=128)
    ap.add_argument("--light", type=int, default=64)
    ap.add_argument("--window", type=int, default=9)
    ap.add_argument("--patterns", type=int, default=105)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--samples", type=int, default=600, help="pixel-channels solved by the scipy loop")
    ap.add_argument("--repeats", type=int, default=3, help="runs of our recovery (median reported)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args(argv)

    g = vitrail.BandGeometry(camera_size=(args.camera, args.camera), light_size=(args.light, args.light),
                             window=args.window)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=3).ltm
    L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=4)
    Y = sim.observe(truth, L, noise=args.noise, seed=5)
    C = Y.shape[3]
    n_pc = args.camera * args.camera * C

    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ltm = vitrail.recover_banded(Y, L, g, threads=args.threads)
        times.append(time.perf_counter() - t0)
    ours_s = statistics.median(times)
    ours_rate = n_pc / ours_s

    rng = np.random.default_rng(0)
    picks = [(int(rng.integers(args.camera)), int(rng.integers(args.camera)), int(rng.integers(C)))
             for _ in range(args.samples)]
    band = ltm.band()
    t0 = time.perf_counter()
    solve_only = 0.0
    worse = 0
    excess = []
    for x, y, c in picks:
        Ln, cells = window_matrix(g, L, x, y, c)
        yn = Y[:, y, x, c].astype(np.float64)
        t1 = time.perf_counter()
        tau, rnorm = scipy.optimize.nnls(Ln.T, yn, maxiter=50 * Ln.shape[0])
        solve_only += time.perf_counter() - t1
        ours = band[y, x, c].reshape(-1)[cells].astype(np.float64)
        r_ours = float(np.linalg.norm(Ln.T @ ours - yn))
        excess.append((r_ours ** 2 - rnorm ** 2) / max(rnorm ** 2, 1e-30))
        worse += r_ours > rnorm * (1 + 1e-4)
    scipy_s = time.perf_counter() - t0
    scipy_rate = args.samples / scipy_s
    scipy_solve_rate = args.samples / solve_only

    md = ltm.metadata
    print(f"eq. (7) benchmark: {g}, P = {args.patterns}, C = {C}, {args.noise:.0%} noise, scipy {scipy.__version__}")
    print(f"  vitrail.recover_banded : {ours_rate:12,.0f} pixel-channels/s  (median of {args.repeats}: {ours_s:.3f} s"
          f" for {n_pc} pixel-channels; {md['grams']} Grams shared by {md['solves']} solves)")
    print(f"  scipy.optimize.nnls    : {scipy_rate:12,.0f} pixel-channels/s  ({args.samples} pixel-channels incl. L_n;"
          f" {scipy_solve_rate:,.0f}/s solve only)")
    print(f"  ratio                  : {ours_rate / scipy_rate:12.1f} x   ({ours_rate / scipy_solve_rate:.1f} x against solve-only)")
    print(f"  objective (squared residual) vs scipy: median relative excess {np.median(excess):+.2e},"
          f" max {np.max(excess):+.2e}; ours worse by >1e-4 on {worse}/{args.samples}")
    print(f"  solver status: {md['solver_failures']} of {md['solves']} solves above the KKT tolerance"
          f" (max relative KKT violation {md['max_kkt_violation']:.2e}); {md['fallbacks']} fallbacks")
    print(f"  SNR of T: {vitrail.snr(truth, ltm):.2f} dB")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"ours_rate": ours_rate, "scipy_rate": scipy_rate, "scipy_solve_rate": scipy_solve_rate,
                       "ratio": ours_rate / scipy_rate, "median_excess": float(np.median(excess)),
                       "solver_failures": md["solver_failures"], "max_kkt_violation": md["max_kkt_violation"],
                       "max_excess": float(np.max(excess))}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
