#!/usr/bin/env python3
"""The measurements behind the README's advice on recovery options, in one run:

* `shift_mode` of eq. (11): a dictionary learnt with shift 1 on one simulated slab, another slab
  recovered by `recover_sparse(..., shift=1)` with shift_mode "auto" (what it chose: the centre
  window when P is at most the material's support cells, else joint), "average" (the Appendix's)
  and "joint", and with shift 0, at several P (Gaussian patterns, 1% noise): SNR of T;
* the same choice under sky frames: eq. (10) with the centre window (auto's choice there) against
  eq. (11)'s average (shift 1), a slab (camera = light) seen through screened frames of a bundled
  HDRI, relit under light the frames never showed (a line, a checkerboard, a floodlight, another
  sky): PSNR against the truth, and the solve time;
* the window condition numbers of natural skies: `sim.natural_illumination` over each bundled
  HDRI (median per channel of cond(L_n), `info.metadata["condition_number"]`).

    .venv/bin/python bench/bench_recovery_choices.py --json bench/results/recovery_choices.json   # ~5 min
    .venv/bin/python bench/bench_recovery_choices.py --smoke                                      # a few seconds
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


def shift_modes(side, atoms, counts, threads):
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(side // 2, side // 2), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=atoms, shift=1, epsilon=0.02, seed=0, epochs=4, threads=threads)
    support = D.metadata.get("support")
    print(f"shift_mode, eq. (11): {g}, heterogeneous, K = {atoms} learnt with shift 1 (support {support}x{support}),"
          f" Gaussian patterns, 1% noise; SNR of T (dB)")
    print(f"  {'P':>4} {'auto (chose)':>20} {'average':>8} {'joint':>8} {'shift 0':>8}")
    rows = []
    for P in counts:
        L = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=3)
        Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
        row = dict(P=P)
        for mode in ("auto", "average", "joint"):
            e = vitrail.recover_sparse(Y, L, g, D, shift=1, shift_mode=mode, threads=threads)
            row[mode] = vitrail.snr(target.ltm, e)
            if mode == "auto":
                row["auto_chose"] = e.metadata["shift_mode"]
        row["shift0"] = vitrail.snr(target.ltm, vitrail.recover_sparse(Y, L, g, D, shift=0, threads=threads))
        rows.append(row)
        print(f"  {P:4d} {row['auto']:10.2f} ({row['auto_chose']:>7}) {row['average']:8.2f} {row['joint']:8.2f}"
              f" {row['shift0']:8.2f}", flush=True)
    return dict(geometry=str(g), atoms=atoms, support=support, rows=rows)


def unseen_lights(n, other):
    line = np.zeros((n, n, 3), np.float32)
    line[:, n // 2] = 1
    yy, xx = np.mgrid[0:n, 0:n]
    board = np.repeat((((yy // 4) + (xx // 4)) % 2).astype(np.float32)[..., None], 3, axis=2)
    return {"line": line, "checkerboard": board, "floodlight": np.ones((n, n, 3), np.float32), "other sky": other}


def shift_under_skies(side, atoms, hdris, threads):
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(side, side), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=atoms, shift=1, epsilon=0.02, seed=0, epochs=6, threads=threads)
    print(f"\neq. (10) centre against eq. (11) average under sky frames: {g}, heterogeneous, K = {atoms} learnt with"
          f" shift 1, 110 frames over 7-19 h (5 planted bad, screened), 1% noise; relit PSNR (dB) under unseen light")
    out = []
    for h in hdris:
        L, _ = sim.natural_illumination((side, side), 110, hdri=h, hours=(7, 19), night_frames=[6, 41, 88],
                                        sun_behind_frames=[17, 63], seed=3, samples=2)
        Lk = vitrail.screen_frames(L).apply(L)
        Y = sim.observe(target.ltm, Lk, noise=0.01, seed=4)
        other, _ = sim.natural_illumination((side, side), 6, hdri="forest" if h != "forest" else "city",
                                            hours=(9, 17), seed=9, samples=2)
        lights = unseen_lights(side, other[3])
        row = dict(hdri=h, frames=int(len(Lk)))
        for name, kw in (("centre", dict(shift=0)), ("average", dict(shift=1, shift_mode="average"))):
            t0 = time.perf_counter()
            e = vitrail.recover_sparse(Y, Lk, g, D, threads=threads, **kw)
            row[name] = dict(seconds=time.perf_counter() - t0, mean_terms=e.metadata["mean_terms"],
                             psnr={k: vitrail.psnr(e.relight(v), target.ltm.relight(v)) for k, v in lights.items()})
        out.append(row)
        for name in ("centre", "average"):
            r = row[name]
            print(f"  {h:<10} {name:<8} " + "  ".join(f"{k} {v:6.2f}" for k, v in r["psnr"].items())
                  + f"  ({r['seconds']:.1f} s, {r['mean_terms']:.1f} terms a row)", flush=True)
    return dict(geometry=str(g), atoms=atoms, rows=out)


def sky_conditioning(side, frames, hdris):
    print(f"\nwindow condition numbers, cond(L_n), median per channel: {side}x{side} light, {frames} frames"
          f" over 7-19 h, 2 samples/px")
    out = {}
    for h in hdris:
        _, info = sim.natural_illumination((side, side), frames, hdri=h, hours=(7, 19), seed=3, samples=2)
        out[h] = dict(info.metadata["condition_number"])
        print(f"  {h:<10} " + "  ".join(f"{k} {v:8.2g}" for k, v in out[h].items()))
    values = [v for c in out.values() for v in c.values()]
    print(f"  range over the {len(hdris)} skies: {min(values):.2g} .. {max(values):.2g}")
    return dict(side=side, frames=frames, per_hdri=out, min=min(values), max=max(values))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=48, help="camera side of the shift-mode slabs (light: half)")
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--patterns", type=int, nargs="+", default=[25, 45, 105])
    ap.add_argument("--sky-side", type=int, default=64)
    ap.add_argument("--sky-frames", type=int, default=110)
    ap.add_argument("--shift-sky-side", type=int, default=32, help="slab side of the sky-frame shift comparison")
    ap.add_argument("--shift-skies", nargs="+", default=["sunrise", "courtyard"])
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    hdris = list(sim.BUNDLED_HDRIS)
    if args.smoke:
        args.side, args.atoms, args.patterns, args.sky_side, args.sky_frames = 16, 32, [25], 16, 90
        args.shift_sky_side, args.shift_skies = 12, args.shift_skies[:1]
        hdris = hdris[:1]
    T = _peers.threads(args.threads)
    warnings.simplefilter("ignore", vitrail.VitrailWarning)
    ctx = _peers.context(T)
    print(_peers.context_line(ctx, peer=False))
    shifts = shift_modes(args.side, args.atoms, args.patterns, T)
    under_skies = shift_under_skies(args.shift_sky_side, args.atoms, args.shift_skies, T)
    skies = sky_conditioning(args.sky_side, args.sky_frames, hdris)
    _peers.write_json(args.json, ctx, args=vars(args), shift_modes=shifts, shift_under_skies=under_skies,
                      sky_condition_numbers=skies)
    return 0


if __name__ == "__main__":
    sys.exit(main())
