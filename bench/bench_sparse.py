#!/usr/bin/env python3
"""Benchmark of eq. (10) at the recovery level: vitrail.recover_sparse beside a per-pixel
SPAMS loop (`spams.lasso(y, D=L_n^T D^T, lambda1=mu, mode=0, pos=True)`, the same l1-ball
problem) on the same slab, patterns, dictionary and per-pixel mu, in the same run. Prints
both throughputs, their ratio, and the SNR of T over the rows SPAMS solved, for both.

    .venv/bin/python bench/bench_sparse.py --atoms 256 --patterns 138
    .venv/bin/python bench/bench_sparse.py --atoms 1024 --patterns 138 --samples 100

mu is the same map for both: 1.1 x the simulated transmittance (the benchmark compares
solvers on identical problems; `mu="auto"` is the library's truth-free rule).
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=32)
    ap.add_argument("--light", type=int, default=16)
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--patterns", type=int, default=138)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--samples", type=int, default=200, help="pixel-channels solved by SPAMS")
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args(argv)
    import spams

    warnings.simplefilter("ignore", vitrail.VitrailWarning)
    g = vitrail.BandGeometry(camera_size=(args.camera,) * 2, light_size=(args.light,) * 2, window=9)
    sample = sim.glass(g, channels=3, seed=1)
    target = sim.glass(g, channels=3, seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=1, epsilon=0.02, seed=0, epochs=4)
    L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=3)
    Y = sim.observe(target.ltm, L, noise=args.noise, seed=4)
    mu = (1.1 * target.transmittance).astype(np.float32)

    t0 = time.perf_counter()
    ours = vitrail.recover_sparse(Y, L, g, D, mu=mu, shift=0, threads=args.threads)
    ours_s = time.perf_counter() - t0
    n_pc = args.camera * args.camera * 3
    ours_rate = n_pc / ours_s

    atoms = D.atoms.reshape(len(D.atoms), -1).astype(np.float64)  # K x nu
    rng = np.random.default_rng(0)
    truth = target.ltm.band()
    est = ours.band()
    picks = []
    while len(picks) < args.samples:
        x, y, c = int(rng.integers(args.camera)), int(rng.integers(args.camera)), int(rng.integers(3))
        if truth[y, x, c].sum() > 0:
            picks.append((x, y, c))
    err_ours = err_spams = sig = 0.0
    obj_ours, obj_spams = [], []
    t0 = time.perf_counter()
    for x, y, c in picks:
        ax, ay = g.anchor(x, y)
        Ln = np.zeros((81, args.patterns))
        for i in range(9):
            for j in range(9):
                u, v = ax - 4 + j, ay - 4 + i
                if 0 <= u < args.light and 0 <= v < args.light:
                    Ln[i * 9 + j] = L[:, v, u, 0]
        A = np.asfortranarray((atoms @ Ln).T)                   # P x K: design of eq. (10)
        yy = np.asfortranarray(Y[:, y, x, c].astype(np.float64)[:, None])
        a = spams.lasso(yy, D=A, lambda1=float(mu[y, x, c]), mode=0, pos=True, numThreads=1)
        a = np.asarray(a.todense()).ravel()
        tau = a @ atoms
        inside = Ln.any(axis=1)
        t = truth[y, x, c].ravel() * inside
        mine = est[y, x, c].ravel()
        sig += t @ t
        err_spams += ((tau * inside - t) ** 2).sum()
        err_ours += ((mine - t) ** 2).sum()
        r = yy.ravel()
        obj_spams.append(float(np.sum((A @ a - r) ** 2)))
        obj_ours.append(float(np.sum((Ln.T @ mine - r) ** 2)))
    spams_s = time.perf_counter() - t0
    spams_rate = len(picks) / spams_s
    print(f"eq. (10) benchmark: {g}, K = {args.atoms}, P = {args.patterns}, {args.noise:.0%} noise, mu = 1.1 x transmittance")
    print(f"  vitrail.recover_sparse : {ours_rate:10,.0f} pixel-channels/s ({ours_s:.2f} s for {n_pc})")
    print(f"  spams.lasso loop       : {spams_rate:10,.0f} pixel-channels/s ({len(picks)} pixel-channels, incl. L_n D)")
    print(f"  ratio                  : {ours_rate / spams_rate:10.1f} x")
    print(f"  SNR of T on those rows : ours {10 * np.log10(sig / err_ours):.2f} dB, SPAMS {10 * np.log10(sig / err_spams):.2f} dB")
    ex = (np.array(obj_ours) - np.array(obj_spams)) / np.maximum(np.array(obj_spams), 1e-30)
    print(f"  objective vs SPAMS     : median relative difference {np.median(ex):+.2e} (negative: ours lower);"
          f" ours lower by >1e-3 on {int((ex < -1e-3).sum())}/{len(ex)}, higher by >1e-3 on {int((ex > 1e-3).sum())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
