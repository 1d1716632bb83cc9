#!/usr/bin/env python3
"""Bagging eq. (10) over frame subsets (`recover_sparse(..., ensemble=N)`) against one recovery,
with few to many controlled patterns: SNR of T against the truth, a floodlight relit (PSNR), eq.
(7)'s floodlight beside them (the bar issue 14 sets), and the time of each, on one run.

    .venv/bin/python bench/bench_ensemble.py                 # 64² camera = light, P in 8 … 80
    .venv/bin/python bench/bench_ensemble.py --patterns 15 25 --members 8 16
    .venv/bin/python bench/bench_ensemble.py --smoke         # a few seconds (CI)

The window: one channel, 64² camera pixels over a 64² light (camera = light), w = 9, heterogeneous
glass; K = 256 atoms learnt with shift 1 on another slab (another seed); zero-mean Gaussian
patterns, 1% noise, mu = 'auto' on both sides; the ensemble's members keep `--fraction` of the
frames each. Timed: the whole recover_sparse call, on `--threads` threads.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402


def snr(ref, x):
    return float(10 * np.log10((ref ** 2).sum() / ((ref - x) ** 2).sum()))


def psnr(ref, x):
    return float(10 * np.log10(ref.max() ** 2 / ((ref - x) ** 2).mean()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=64, help="camera = light side (pixels)")
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--patterns", type=int, nargs="+", default=[8, 15, 25, 40, 80])
    ap.add_argument("--members", type=int, nargs="+", default=[16], help="ensemble sizes N")
    ap.add_argument("--fraction", type=float, default=0.9, help="frames each member keeps")
    ap.add_argument("--seed", type=int, default=1, help="glass and dictionary seeds derive from it")
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    if args.smoke:
        args.camera, args.atoms, args.patterns, args.members = 24, 32, [8, 15], [4]
    warnings.simplefilter("ignore", vitrail.VitrailWarning)
    T = _peers.threads(args.threads)
    ctx = _peers.context(T)
    print(f"# {_peers.context_line(ctx, peer=False)}")
    side = args.camera
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(side, side), window=9)
    truth = sim.glass(g, channels=1, material="heterogeneous", seed=args.seed)
    train_side = max(48, side + side // 2)
    train = sim.glass(vitrail.BandGeometry(camera_size=(train_side, train_side), light_size=(train_side, train_side),
                                           window=9), channels=1, material="heterogeneous", seed=args.seed + 1)
    D = vitrail.learn_dictionary(train.ltm, atoms=args.atoms, shift=1, epsilon=0.02, seed=2, epochs=4)
    band = truth.ltm.band()
    flood = np.ones((side, side, 1), np.float32)
    y_flood = truth.ltm.relight(flood)
    print(f"window {side}² camera = light, w = 9, K = {args.atoms} (learnt with shift 1 on another slab), zero-mean "
          f"Gaussian patterns, 1% noise, mu = 'auto'; ensemble members keep {args.fraction:.0%} of the frames; "
          f"{T} thread(s)")
    rows = []
    for P in args.patterns:
        L = sim.patterns("gaussian", P, light_size=g.light_size, seed=5)
        Y = sim.observe(truth.ltm, L, noise=0.01, seed=6)
        eq7 = vitrail.recover_banded(Y, L, g, threads=T)
        t0 = time.perf_counter()
        one = vitrail.recover_sparse(Y, L, g, D, threads=T, ensemble=0)
        t_one = time.perf_counter() - t0
        row = dict(P=P, eq7_flood_db=psnr(y_flood, eq7.relight(flood)), one_snr_db=snr(band, one.decode().band()),
                   one_flood_db=psnr(y_flood, one.relight(flood)), one_s=t_one, one_terms=one.metadata["mean_terms"],
                   ensembles=[])
        line = (f"  P = {P:>3}: eq. (7) floodlight {row['eq7_flood_db']:6.2f} dB | one recovery SNR of T "
                f"{row['one_snr_db']:6.2f} dB, floodlight {row['one_flood_db']:6.2f} dB ({t_one:5.2f} s)")
        for N in args.members:
            t0 = time.perf_counter()
            ens = vitrail.recover_sparse(Y, L, g, D, threads=T, ensemble=N, ensemble_fraction=args.fraction)
            t_ens = time.perf_counter() - t0
            e = dict(members=N, snr_db=snr(band, ens.decode().band()), flood_db=psnr(y_flood, ens.relight(flood)),
                     seconds=t_ens, terms=ens.metadata["mean_terms"])
            row["ensembles"].append(e)
            line += (f" | ensemble of {N}: {e['snr_db']:6.2f} dB ({e['snr_db'] - row['one_snr_db']:+.2f}), floodlight "
                     f"{e['flood_db']:6.2f} ({e['flood_db'] - row['one_flood_db']:+.2f}) ({t_ens:5.2f} s, "
                     f"{t_ens / t_one:.0f}x, {e['terms']:.0f} terms a row against {row['one_terms']:.0f})")
        print(line, flush=True)
        rows.append(row)
    gains = [e["snr_db"] - r["one_snr_db"] for r in rows for e in r["ensembles"]]
    print(f"ensemble against one recovery, SNR of T: {min(gains):+.2f} … {max(gains):+.2f} dB over {len(gains)} cases")
    print(f"machine load average at end: {os.getloadavg()[0]:.1f}")
    _peers.write_json(args.json, ctx, args=vars(args), rows=rows, load_average_end=os.getloadavg()[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
