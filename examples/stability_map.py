#!/usr/bin/env python3
"""Stability map: SNR of T recovered by each method against the illumination's condition
number and the number of frames P, on a simulated slab with 1% noise.

The illuminations are (M x P) matrices U diag(s) V^T with random orthonormal U, V and
singular values s spread log-uniformly from 1 down to 1/cond; the methods are eq. (7)
(recover_banded), eq. (10) per channel and eq. (12) coupled (recover_sparse with a learnt
dictionary), and the Fig. 17 baselines (recover_l1l2, recover_block_sparse). Cells the method
flagged (under-determined, solver failures) are marked with a dot; a cell is never NaN — the
suite in tests/python/test_stability.py asserts that.

Writes stability_map.png (one heat map per method) and stability_map.json into --out.

    .venv/bin/python examples/stability_map.py --out out/stability_map
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim


def conditioned_light(M, P, cond, side, seed):
    rng = np.random.default_rng(seed)
    r = min(M, P)
    U, _ = np.linalg.qr(rng.standard_normal((M, r)))
    V, _ = np.linalg.qr(rng.standard_normal((P, r)))
    s = np.logspace(0, -np.log10(cond), r)
    L = ((U * s) @ V.T).T.reshape(P, side, side, 1) * np.sqrt(M * P / r)
    return np.ascontiguousarray(np.repeat(L, 3, axis=-1), dtype=np.float32)


def relit_snr(truth, ltm, lights):
    signal = error = 0.0
    for light in lights:
        ref, out = truth.relight(light).astype(np.float64), ltm.relight(light).astype(np.float64)
        signal += (ref ** 2).sum()
        error += ((ref - out) ** 2).sum()
    return 10 * np.log10(signal / max(error, 1e-300))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/stability_map")
    ap.add_argument("--size", type=int, default=12, help="camera and light plane side")
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--conds", default="1e1,1e2,1e3,1e4,1e5,1e6,1e7,1e8")
    ap.add_argument("--frames", default="8,15,25,40,60,90")
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--atoms", type=int, default=64)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    conds = [float(c) for c in args.conds.split(",")]
    counts = [int(p) for p in args.frames.split(",")]

    n, w = args.size, args.window
    g = vitrail.BandGeometry(camera_size=(n, n), light_size=(n, n), window=w)
    big = vitrail.BandGeometry(camera_size=(2 * n, 2 * n), light_size=(2 * n, 2 * n), window=w)
    D = vitrail.learn_dictionary(sim.glass(big, channels=3, seed=31).ltm, atoms=args.atoms, shift=1, epsilon=0.02,
                                 seed=0, epochs=6)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=32).ltm
    rng = np.random.default_rng(5)
    lights = [np.ascontiguousarray(np.repeat(rng.random((n, n, 1)), 3, axis=-1), dtype=np.float32) for _ in range(4)]
    methods = {
        "eq. (7) banded": lambda Y, L: vitrail.recover_banded(Y, L, g),
        "eq. (10) sparse": lambda Y, L: vitrail.recover_sparse(Y, L, g, D),
        "eq. (12) coupled": lambda Y, L: vitrail.recover_sparse(Y, L, g, D, coupled=True),
        "l1-l2": lambda Y, L: vitrail.recover_l1l2(Y, L, g),
        "block sparse": lambda Y, L: vitrail.recover_block_sparse(Y, L, g),
    }
    snr = {m: np.zeros((len(counts), len(conds))) for m in methods}
    flagged = {m: np.zeros((len(counts), len(conds)), bool) for m in methods}
    t0 = time.time()
    for i, P in enumerate(counts):
        for j, cond in enumerate(conds):
            L = conditioned_light(n * n, P, cond, n, seed=100 * i + j)
            Y = sim.observe(truth, L, noise=args.noise, seed=7)
            for name, run in methods.items():
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", vitrail.VitrailWarning)
                    est = run(Y, L)
                # The coupled LTM's slots are interchangeable under white light: score relit images
                # for every method, so that the maps compare like with like.
                snr[name][i, j] = relit_snr(truth, est, lights)
                flagged[name][i, j] = bool(caught) or est.metadata["solver_failures"] > 0
    print(f"{len(counts) * len(conds) * len(methods)} recoveries in {time.time() - t0:.1f} s")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo = min(float(v.min()) for v in snr.values())
    hi = max(float(v.max()) for v in snr.values())
    fig, axes = plt.subplots(1, len(methods), figsize=(3.2 * len(methods), 3.6), sharey=True)
    for ax, name in zip(axes, methods):
        im = ax.imshow(snr[name], origin="lower", cmap="viridis", vmin=lo, vmax=hi, aspect="auto")
        for i in range(len(counts)):
            for j in range(len(conds)):
                ax.text(j, i, f"{snr[name][i, j]:.0f}", ha="center", va="center", fontsize=6,
                        color="white" if snr[name][i, j] < (lo + hi) / 2 else "black")
                if flagged[name][i, j]:
                    ax.plot(j + 0.33, i + 0.3, "o", ms=2.5, color="red")
        ax.set_xticks(range(len(conds)), [f"{c:.0e}" for c in conds], rotation=60, fontsize=6)
        ax.set_yticks(range(len(counts)), [str(p) for p in counts], fontsize=7)
        ax.axhline(next((k for k, p in enumerate(counts) if p > w * w), len(counts)) - 0.5, color="w", lw=0.8, ls="--")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("condition number", fontsize=8)
    axes[0].set_ylabel(f"frames P (dashed: P = nu = {w * w})", fontsize=8)
    fig.colorbar(im, ax=axes, shrink=0.8, label="relit SNR (dB)")
    fig.suptitle(f"Stability map: {n}x{n} slab, window {w}, {args.noise:.0%} noise (red dot: flagged)", fontsize=9)
    fig.savefig(os.path.join(args.out, "stability_map.png"), dpi=150, bbox_inches="tight")
    plt.close(fig)
    with open(os.path.join(args.out, "stability_map.json"), "w") as f:
        json.dump(dict(conds=conds, frames=counts, noise=args.noise, window=w,
                       snr_db={m: np.round(v, 2).tolist() for m, v in snr.items()},
                       flagged={m: v.tolist() for m, v in flagged.items()}), f, indent=1)
    print("wrote", os.path.join(args.out, "stability_map.png"), "and stability_map.json")


if __name__ == "__main__":
    main()
