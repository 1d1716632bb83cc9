#!/usr/bin/env python3
"""Material dictionaries and compressive acquisition (the paper's Figs. 10b-14), end to end:

1. simulate two slabs of one glass material; learn a K-atom dictionary from the first
   (Algorithm 1) and write its atoms as a montage (Figs. 11-12);
2. acquire the second slab under P Gaussian patterns (1% noise) for P below and above nu and
   recover it with eq. (7) and with eq. (10)/(11) in the dictionary; chart T's SNR against P
   (Figs. 10b, 13);
3. show the PSF of a bubble pixel recovered from 85 down to 5 patterns (Fig. 14).

    .venv/bin/python examples/dictionary_demo.py --out out/dictionary
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim


def montage(atoms, cols=None, pad=1):
    K, w, _ = atoms.shape
    cols = cols or int(np.ceil(np.sqrt(K)))
    rows = int(np.ceil(K / cols))
    out = np.ones((rows * (w + pad) + pad, cols * (w + pad) + pad), np.float32)
    for k in range(K):
        r, c = divmod(k, cols)
        a = atoms[k] / max(float(atoms[k].max()), 1e-12)
        out[pad + r * (w + pad): pad + r * (w + pad) + w, pad + c * (w + pad): pad + c * (w + pad) + w] = a
    return out


def centre(psf, w):
    o = (psf.shape[-1] - w) // 2
    return psf[o:o + w, o:o + w] if o > 0 else psf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/dictionary")
    ap.add_argument("--camera", type=int, default=48)
    ap.add_argument("--light", type=int, default=24)
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--shift", type=int, default=1, help="delta: translations pooled in learning, and eq. (11)")
    ap.add_argument("--counts", default="5,15,25,45,65,85,105,140")
    ap.add_argument("--noise", type=float, default=0.01)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    warnings.simplefilter("ignore", vitrail.VitrailWarning)

    g = vitrail.BandGeometry(camera_size=(args.camera,) * 2, light_size=(args.light,) * 2, window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)

    print(f"[1/3] learning K = {args.atoms} atoms from a sample slab (Algorithm 1, delta = {args.shift})")
    t0 = time.perf_counter()
    D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=args.shift, material="simulated heterogeneous",
                                 epsilon=0.01, seed=0)
    learn_s = time.perf_counter() - t0
    vitrail.save_dictionary_exr(D, os.path.join(args.out, "dictionary.exr"))
    big = np.kron(montage(D.atoms), np.ones((6, 6), np.float32))  # nearest-neighbour zoom: cells stay crisp
    plt.imsave(os.path.join(args.out, "atoms_montage.png"), big, cmap="magma")
    print(f"      {learn_s:.1f} s; atoms montage written")

    print("[2/3] SNR of T against P, eq. (7) and eq. (10)")
    counts = [int(c) for c in args.counts.split(",")]
    Lall = sim.patterns("gaussian", max(counts), light_size=g.light_size, channels=1, seed=3)
    Yall = sim.observe(target.ltm, Lall, noise=args.noise, seed=4)
    rows, recovered = [], {}
    for P in counts:
        Y, L = Yall[:P], Lall[:P]
        e7 = vitrail.recover_banded(Y, L, g)
        shift = args.shift
        t0 = time.perf_counter()
        e10 = vitrail.recover_sparse(Y, L, g, D, mu="auto", shift=shift)  # shift_mode "auto"
        secs = time.perf_counter() - t0
        recovered[P] = e10
        rows.append({"P": P, "eq7_db": vitrail.snr(target.ltm, e7), "eq10_db": vitrail.snr(target.ltm, e10),
                     "shift": shift, "shift_mode": e10.metadata["shift_mode"], "eq10_seconds": secs, "terms_per_row": e10.metadata["mean_terms"]})
        print(f"      P = {P:3d}: eq. (7) {rows[-1]['eq7_db']:6.2f} dB   eq. (10) {rows[-1]['eq10_db']:6.2f} dB"
              f"  ({e10.metadata['shift_mode']} shifts, {secs:.1f} s)")
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot(counts, [r["eq7_db"] for r in rows], "o-", label="eq. (7), NNLS")
    ax.plot(counts, [r["eq10_db"] for r in rows], "s-", label=f"eq. (10), K = {args.atoms}")
    ax.axvline(g.nu, color="gray", ls="--", lw=1)
    ax.set_xlabel("number of Gaussian patterns P")
    ax.set_ylabel("SNR of T (dB)")
    ax.set_title("Figs. 10(b), 13: compressive vs one-off recovery")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "snr_vs_p.png"))

    print("[3/3] PSF gallery at a bubble pixel (Fig. 14)")
    ys, xs = np.nonzero(target.labels == sim.BUBBLE)
    if len(ys):
        y, x = int(ys[len(ys) // 2]), int(xs[len(xs) // 2])
        c = 2
        gallery = [("truth", target.ltm.band()[y, x, c])]
        for P in sorted((p for p in counts if p <= 85), reverse=True):
            gallery.append((f"P = {P}", centre(recovered[P].band()[y, x, c], 9)))
        fig, axes = plt.subplots(1, len(gallery), figsize=(1.6 * len(gallery), 2), dpi=120)
        for axis, (name, psf) in zip(np.atleast_1d(axes), gallery):
            axis.imshow(psf, cmap="magma")
            axis.set_title(name, fontsize=8)
            axis.axis("off")
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "bubble_psf_gallery.png"))
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump({"learn_seconds": learn_s, "atoms": args.atoms, "rows": rows}, f, indent=2)
    print(f"wrote {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
