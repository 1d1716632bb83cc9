#!/usr/bin/env python3
"""How well `vitrail.plan_capture` predicts: its expected relit SNR beside what eq. (10) achieves
on the same frames, for skies of growing length and for controlled patterns.

A simulated slab (heterogeneous glass, 24² camera and light, window 9) and a K = 128 dictionary
learnt on another slab of the same material; each capture is observed with 1 % noise, recovered
by `recover_sparse` and relit under a floodlight, a checkerboard of 2-pixel squares and a line
every 9 pixels; the plan sees only the illuminations and the dictionary.

    .venv/bin/python examples/plan_capture_check.py [--json bench/results/plan_capture.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "python"))
import natural_like  # noqa: E402  (the sky frames the tests use: real HDRIs when the package has them)


def test_lights(n):
    i, j = np.mgrid[0:n, 0:n]
    return {"floodlight": np.ones((n, n), np.float32),
            "checkerboard": (((i // 2) + (j // 2)) % 2).astype(np.float32),
            "line": (j % 9 == 4).astype(np.float32)}


def relit_db(truth, ltm, img):
    l = np.ascontiguousarray(np.repeat(img[..., None], 3, axis=-1))
    ref, out = truth.relight(l).astype(float), ltm.relight(l).astype(float)
    return float(10 * np.log10((ref ** 2).sum() / ((ref - out) ** 2).sum()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the table here")
    ap.add_argument("--size", type=int, default=24)
    args = ap.parse_args(argv)
    n, w = args.size, 9
    g = vitrail.BandGeometry(camera_size=(n, n), light_size=(n, n), window=w)
    big = vitrail.BandGeometry(camera_size=(2 * n, 2 * n), light_size=(2 * n, 2 * n), window=w)
    D = vitrail.learn_dictionary(sim.glass(big, channels=3, material="heterogeneous", seed=21).ltm, atoms=128,
                                 shift=1, epsilon=0.02, seed=0, epochs=6)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=22).ltm
    lights = test_lights(n)
    sky = natural_like.frames(g.light_size, 138, seed=4)
    cases = [(f"sky, first {P} frames", np.ascontiguousarray(sky[:P])) for P in (8, 25, 60, len(sky))]
    for P in (15, 40, 120):
        G = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=1)
        cases.append((f"Gaussian, P = {P}", np.ascontiguousarray(np.repeat(G, 3, axis=-1))))
        cases.append((f"|Gaussian|, P = {P}", np.ascontiguousarray(np.abs(np.repeat(G, 3, axis=-1)))))
    rows = []
    print(f"plan_capture against eq. (10), {n}² slab, window {w}, K = 128, 1% noise (vitrail {vitrail.__version__})")
    print(f"{'capture':24s} " + "  ".join(f"{k:>22s}" for k in lights))
    for name, L in cases:
        Y = sim.observe(truth, L, noise=0.01, seed=3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", vitrail.VitrailWarning)
            ltm = vitrail.recover_sparse(Y, L, g, D)
        plan = vitrail.plan_capture(L, g, D, noise=0.01, lights={f"{k} (plane)": v for k, v in lights.items()})
        row = {"capture": name, "frames": len(L), "resolved": plan.resolved, "min_uniform_seen": plan.min_uniform_seen}
        cells = []
        for k, img in lights.items():
            pred, act = plan.expected_db[f"{k} (plane)"], relit_db(truth, ltm, img)
            row[k] = {"expected_db": pred, "eq10_db": act}
            cells.append(f"plan {pred:5.1f} eq10 {act:5.1f}")
        rows.append(row)
        print(f"{name:24s} " + "  ".join(f"{c:>22s}" for c in cells), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"version": vitrail.__version__, "size": n, "window": w, "atoms": 128, "rows": rows}, f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
