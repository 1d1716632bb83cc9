#!/usr/bin/env python3
"""The main job, end to end on built-in data: simulate a stained-glass slab, acquire it under
controlled Gaussian patterns with 1% noise, recover its banded LTM with eq. (7), relight it
under new light, write images and print the SNR.

    .venv/bin/python examples/slab_demo.py --out out/demo
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vitrail  # noqa: E402
import vitrail.simulate as sim  # noqa: E402
from common import checkerboard, floodlight, projected_line, save_png  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo", help="output folder (created)")
    ap.add_argument("--camera", type=int, default=128, help="camera width = height in pixels")
    ap.add_argument("--light", type=int, default=64, help="light plane width = height in pixels")
    ap.add_argument("--window", type=int, default=9, help="window width w (odd)")
    ap.add_argument("--patterns", type=int, default=105, help="number of Gaussian patterns P")
    ap.add_argument("--noise", type=float, default=0.01, help="noise std relative to the RMS observation")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    g = vitrail.BandGeometry(camera_size=(args.camera, args.camera), light_size=(args.light, args.light),
                             window=args.window)
    print(f"[1/4] simulating a heterogeneous slab: {g}")
    slab = sim.glass(g, channels=3, material="heterogeneous", seed=args.seed)
    truth = slab.ltm

    print(f"[2/4] acquiring it under {args.patterns} Gaussian patterns, {args.noise:.1%} noise")
    L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=args.seed + 1)
    Y = sim.observe(truth, L, noise=args.noise, seed=args.seed + 2)

    print("[3/4] recovering the banded LTM, eq. (7)")
    t0 = time.perf_counter()
    ltm = vitrail.recover_banded(Y, L, g)
    seconds = time.perf_counter() - t0
    snr = vitrail.snr(truth, ltm)
    n_pc = args.camera * args.camera * 3
    print(f"      T's SNR = {snr:.2f} dB   ({seconds:.2f} s, {n_pc / seconds:,.0f} pixel-channels/s)")

    print("[4/4] relighting under new light")
    lights = {
        "floodlight": floodlight(g.light_size),
        "projected_line": projected_line(g.light_size),
        "checkerboard": checkerboard(g.light_size, cell=max(2, args.light // 8)),
    }
    results = {}
    for name, light in lights.items():
        ref = truth.relight(light)
        img = ltm.relight(light)
        p = vitrail.psnr(img, ref)
        results[name] = p
        exposure = 1.0 / max(float(np.percentile(ref, 99.5)), 1e-6)
        save_png(os.path.join(args.out, f"relit_{name}_truth.png"), ref, exposure)
        save_png(os.path.join(args.out, f"relit_{name}_recovered.png"), img, exposure)
        save_png(os.path.join(args.out, f"light_{name}.png"), light)
        print(f"      {name:15s} PSNR = {p:6.2f} dB")
    summary = {
        "geometry": repr(g), "patterns": args.patterns, "noise": args.noise,
        "snr_db": snr, "recovery_seconds": seconds, "pixel_channels_per_second": n_pc / seconds,
        "relit_psnr_db": results, "metadata": {k: v for k, v in ltm.metadata.items()},
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2, default=str)
    print(f"wrote {args.out}/summary.json and the relit images")
    return 0


if __name__ == "__main__":
    sys.exit(main())
