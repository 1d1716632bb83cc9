#!/usr/bin/env python3
"""Fig. 16 under natural light: a slab recovered from a time-lapse of real HDRI skies behind it,
relit by a projected line and a checkerboard; eq. (10) per channel beside the coupled eq. (12).

Steps: simulate two slabs of one heterogeneous glass; learn a K-atom dictionary (Algorithm 1) on
the first; build a natural illumination ensemble (the light behind a south window over 36 hours
of a bundled HDRI, with planted night and sun-behind frames); screen the frames; observe the
second slab through the kept frames with 1% noise; recover it with eq. (10); relight and write
PNGs. Then the per-channel vs coupled trade-off in two worlds: glass that transports each colour
channel on its own (eq. 10's premise) and spectrally uniform light (eq. 12's), each with the red
channel's detail cut to `--red-contrast` (ill-conditioned red).

    .venv/bin/python examples/natural_light_demo.py --out out/natural            # 64x64, ~2 min
    .venv/bin/python examples/natural_light_demo.py --size 32 --out out/natural  # the test's size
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
from common import checkerboard, projected_line, save_png  # noqa: E402

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


def white_transport(ltm, g):
    """The transport an LTM applies to spectrally uniform (white) light (coupled slots summed)."""
    if ltm.coupling == vitrail.Coupling.COUPLED:
        return vitrail.Ltm.from_band(np.ascontiguousarray(ltm.band().sum(axis=3)), g)
    return ltm


def channel_snr(truth, est, g):
    t, e = white_transport(truth, g).band(), white_transport(est, g).band()
    return [vitrail.snr(vitrail.Ltm.from_band(np.ascontiguousarray(t[:, :, c:c + 1]), g),
                        vitrail.Ltm.from_band(np.ascontiguousarray(e[:, :, c:c + 1]), g)) for c in range(3)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/natural")
    ap.add_argument("--size", type=int, default=64, help="camera = light plane width = height")
    ap.add_argument("--atoms", type=int, default=256, help="dictionary size K")
    ap.add_argument("--frames", type=int, default=105, help="kept frames P")
    ap.add_argument("--hdri", default="sunrise", help=f"bundled name {sim.BUNDLED_HDRIS} or a path")
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--red-contrast", type=float, default=0.15, help="red detail factor of the trade-off runs")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    n = args.size
    g = vitrail.BandGeometry(camera_size=(n, n), light_size=(n, n), window=9)
    t0 = time.time()
    print(f"[1/5] two slabs of one glass and a K={args.atoms} dictionary learnt on the first ({g})")
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=1, epsilon=0.02, seed=0, epochs=6)

    night, behind = [6, 41, 88], [17, 63]
    P = args.frames + len(night) + len(behind)
    print(f"[2/5] {P} frames of '{args.hdri}' behind the window over 36 h (planted: night {night}, sun {behind})")
    L, info = sim.natural_illumination((n, n), P, hdri=args.hdri, hours=(7, 19), night_frames=night,
                                       sun_behind_frames=behind, seed=args.seed, samples=2)
    cond = info.metadata["condition_number"]
    print("      window condition numbers (median): " + ", ".join(f"{k} {v:.2g}" for k, v in cond.items()))
    report = vitrail.screen_frames(L)
    print("[3/5] screening\n      " + report.summary().replace("\n", "\n      "))
    Lk = report.apply(L)
    Y = sim.observe(target.ltm, Lk, noise=args.noise, seed=4)

    print("[4/5] eq. (10) per channel, mu='auto'; relighting")
    est = vitrail.recover_sparse(Y, Lk, g, D)
    results = dict(condition_number=cond, rejected=report.rejected, kept=len(report.kept),
                   snr_T=vitrail.snr(target.ltm, est))
    for name, light in [("line", projected_line((n, n), width=1, angle_deg=0.0)), ("checkerboard", checkerboard((n, n), cell=n // 8))]:
        ref, got = target.ltm.relight(light), est.relight(light)
        results[f"psnr_{name}"] = vitrail.psnr(got, ref)
        peak = float(ref.max()) or 1.0
        save_png(os.path.join(args.out, f"{name}_truth.png"), ref, 1 / peak)
        save_png(os.path.join(args.out, f"{name}_eq10.png"), got, 1 / peak)
        print(f"      {name}: PSNR {results['psnr_' + name]:.2f} dB")
    for p in (0, len(Lk) // 2):
        save_png(os.path.join(args.out, f"sky_frame{p:03d}.png"), Lk[p], 0.5 / max(float(Lk[p].mean()), 1e-12))

    print(f"[5/5] eq. (10) vs eq. (12), red detail x{args.red_contrast} (T SNR for white light, dB)")
    Lc, infoc = sim.natural_illumination((n, n), args.frames, hdri=args.hdri, hours=(7, 19), seed=args.seed,
                                         samples=2, channel_contrast=(args.red_contrast, 1.0, 1.0))
    band = target.ltm.band()[:, :, :, None]
    worlds = {
        "per-channel glass": band * np.eye(3, dtype=np.float32)[None, None, :, :, None, None],
        "spectrally uniform light": band * LUMA[None, None, None, :, None, None],
    }
    trade = {}
    for world, cb in worlds.items():
        truth = vitrail.Ltm.from_band(np.ascontiguousarray(cb), g, True)
        Yw = sim.observe(truth, Lc, noise=args.noise, seed=5)
        for name, kw in [("eq10", {}), ("eq12", dict(coupled=True))]:
            e = vitrail.recover_sparse(Yw, Lc, g, D, **kw)
            s = vitrail.snr(target.ltm, white_transport(e, g))
            per = channel_snr(target.ltm, e, g)
            trade[f"{world} / {name}"] = dict(snr=s, per_channel=per)
            print(f"      {world:25s} {name}: {s:6.2f}  (R {per[0]:.2f}, G {per[1]:.2f}, B {per[2]:.2f})")
    results["tradeoff"] = trade
    results["condition_number_red_cut"] = infoc.metadata["condition_number"]
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(results, f, indent=2, default=float)
    print(f"done in {time.time() - t0:.0f} s; images and results.json in {args.out}")
    return results


if __name__ == "__main__":
    main()
