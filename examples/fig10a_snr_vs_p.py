#!/usr/bin/env python3
"""The paper's Fig. 10(a): SNR of T recovered by eq. (7) against the number of Gaussian
patterns P, from under-determined (P <= nu) to well over-determined, with 1% noise.
Writes snr_vs_p.png and snr_vs_p.json into --out.

    .venv/bin/python examples/fig10a_snr_vs_p.py --out out/fig10a
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import vitrail
import vitrail.simulate as sim


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fig10a")
    ap.add_argument("--camera", type=int, default=64)
    ap.add_argument("--light", type=int, default=32)
    ap.add_argument("--window", type=int, default=9)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--counts", default="10,25,50,70,81,90,105,120,140,160,180,200")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import warnings

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = vitrail.BandGeometry(camera_size=(args.camera,) * 2, light_size=(args.light,) * 2, window=args.window)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=11).ltm
    counts = [int(c) for c in args.counts.split(",")]
    Lall = sim.patterns("gaussian", max(counts), light_size=g.light_size, channels=1, seed=12)
    Yall = sim.observe(truth, Lall, noise=args.noise, seed=13)
    rows = []
    for P in counts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", vitrail.VitrailWarning)  # P <= nu is the point here
            ltm = vitrail.recover_banded(Yall[:P], Lall[:P], g)
        s = vitrail.snr(truth, ltm)
        rows.append({"P": P, "snr_db": s, "underdetermined": int(ltm.metadata["underdetermined"])})
        print(f"P = {P:4d}  SNR = {s:6.2f} dB{'  (under-determined)' if P <= g.nu else ''}")
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot([r["P"] for r in rows], [r["snr_db"] for r in rows], "o-", label="eq. (7), NNLS")
    ax.axvline(g.nu, color="gray", ls="--", lw=1)
    ax.text(g.nu, ax.get_ylim()[0], f"  ν = {g.nu}", color="gray", va="bottom")
    ax.set_xlabel("number of patterns P")
    ax.set_ylabel("SNR of T (dB)")
    ax.set_title(f"Fig. 10(a): one-off recovery, {args.noise:.0%} noise, {args.window}×{args.window} window")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "snr_vs_p.png"))
    with open(os.path.join(args.out, "snr_vs_p.json"), "w") as f:
        json.dump(rows, f, indent=2)
    print(f"wrote {args.out}/snr_vs_p.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
