#!/usr/bin/env python3
"""The paper's Fig. 17: the same light transport function recovered under natural light by
(a) l2 with non-negativity (eq. 7), (b) l1-l2 with non-negativity, (c) block sparsity with
non-negativity, and by the dictionary prior, (d) eq. (10) and (e) eq. (11) — with the support
compactness of every method (share of energy outside the true support) and relit renders of a
projected line and a checkerboard (Figs. 16, 18), lights the sky frames never span.

Writes into --out: fig17.png (the LTF montage), relit.png (line and checkerboard per method)
and fig17.json (every figure quoted).

    .venv/bin/python examples/fig17_baselines.py --out out/fig17_baselines
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import checkerboard, projected_line, to_display  # noqa: E402

import vitrail  # noqa: E402
import vitrail.simulate as sim  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fig17_baselines")
    ap.add_argument("--size", type=int, default=32, help="camera and light plane side (pixels)")
    ap.add_argument("--frames", type=int, default=105, help="natural frames before screening (the paper: 105)")
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--hdri", default="sunrise")
    ap.add_argument("--channel", type=int, default=2, help="channel shown (the paper shows blue)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    warnings.simplefilter("ignore", vitrail.VitrailWarning)  # the baselines' flags are reported below

    n = args.size
    g = vitrail.BandGeometry(camera_size=(n, n), light_size=(n, n), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=args.seed + 1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=args.seed + 2)
    truth = target.ltm
    t0 = time.time()
    D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=1, epsilon=0.02, seed=args.seed, epochs=6)
    print(f"dictionary: K={args.atoms} learnt on another slab in {time.time() - t0:.1f} s")
    L, _ = sim.natural_illumination(g.light_size, args.frames, hdri=args.hdri, hours=(6.0, 20.0), seed=args.seed + 3)
    screening = vitrail.screen_frames(L)
    L = np.ascontiguousarray(L[screening.kept])
    Y = sim.observe(truth, L, noise=args.noise, seed=args.seed + 4)
    print(f"natural light: {len(screening.kept)} frames kept of {args.frames} ({args.hdri}, 06-20 h)")

    methods = {
        "(a) l2, eq. (7)": lambda: vitrail.recover_banded(Y, L, g),
        "(b) l1-l2": lambda: vitrail.recover_l1l2(Y, L, g),
        "(c) block sparse": lambda: vitrail.recover_block_sparse(Y, L, g),
        "(d) eq. (10)": lambda: vitrail.recover_sparse(Y, L, g, D),
        "(e) eq. (11)": lambda: vitrail.recover_sparse(Y, L, g, D, shift=1, shift_mode="average"),  # the Appendix
    }
    lights = {"line": projected_line(g.light_size, width=2), "checkerboard": checkerboard(g.light_size, cell=4)}
    refs = {k: truth.relight(v) for k, v in lights.items()}

    # The pixel shown: a bubble if the slab has one (a heterogeneity the baselines lose), else the centre.
    labels = np.asarray(target.labels)
    ys, xs = np.nonzero(labels == sim.BUBBLE) if (labels == sim.BUBBLE).any() else (np.array([n // 2]), np.array([n // 2]))
    px, py = int(xs[len(xs) // 2]), int(ys[len(ys) // 2])
    c = args.channel

    results, ltfs, relit = {}, {"truth": truth.band()[py, px, c]}, {}
    for name, run in methods.items():
        t0 = time.time()
        est = run()
        dt = time.time() - t0
        band = est.decode().band() if est.kind == "coded" else est.band()
        off = (band.shape[-1] - 9) // 2
        ltfs[name] = band[py, px, c, off:off + 9, off:off + 9] if off else band[py, px, c]
        comp = vitrail.compactness(est, truth)
        results[name] = dict(
            seconds=round(dt, 2),
            snr_db=None if est.geometry.window != 9 else round(vitrail.snr(truth, est), 2),
            compactness_truth=round(comp.energy_weighted, 4),
            compactness_component=round(vitrail.compactness(est).mean, 4),
            **{f"psnr_{k}_db": round(vitrail.psnr(est.relight(v), refs[k]), 2) for k, v in lights.items()},
            solver_failures=int(est.metadata["solver_failures"]),
            flags=[line.split(":")[0] for line in str(est.metadata.get("warning", "")).splitlines() if line])
        relit[name] = {k: est.relight(v) for k, v in lights.items()}
        print(f"{name:18s} {dt:6.2f} s  " + "  ".join(f"{k}={v}" for k, v in results[name].items() if k != "seconds"))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["truth"] + list(methods)
    vmax = max(float(v.max()) for v in ltfs.values())
    fig, axes = plt.subplots(1, len(names), figsize=(2.3 * len(names), 2.8))
    for ax, name in zip(axes, names):
        ax.imshow(ltfs[name], cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
        caption = name if name == "truth" else f"{name}\noff-support {results[name]['compactness_truth']:.3f}"
        ax.set_title(caption, fontsize=8)
        ax.axis("off")
    fig.suptitle(f"Fig. 17: LTF of pixel ({px}, {py}), channel {'RGB'[c]}, natural light, P = {len(L)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "fig17.png"), dpi=150)
    plt.close(fig)

    fig, axes = plt.subplots(len(lights), len(names), figsize=(2.3 * len(names), 2.9 * len(lights)))
    for r, k in enumerate(lights):
        peak = float(refs[k].max())
        for col, name in enumerate(names):
            img = refs[k] if name == "truth" else relit[name][k]
            axes[r, col].imshow(to_display(img / max(peak, 1e-12)))
            axes[r, col].set_title(name if name == "truth" else f"{name}\n{results[name][f'psnr_{k}_db']} dB",
                                   fontsize=8)
            axes[r, col].axis("off")
    fig.suptitle("Relit under a projected line (Fig. 16) and a checkerboard (Fig. 18)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "relit.png"), dpi=150)
    plt.close(fig)

    summary = dict(pixel=[px, py], channel=c, frames=len(L), frames_rejected=screening.rejected and
                   {str(k): v for k, v in screening.rejected.items()}, noise=args.noise, atoms=args.atoms,
                   hdri=args.hdri, methods=results)
    with open(os.path.join(args.out, "fig17.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print("wrote", ", ".join(os.path.join(args.out, p) for p in ("fig17.png", "relit.png", "fig17.json")))


if __name__ == "__main__":
    main()
