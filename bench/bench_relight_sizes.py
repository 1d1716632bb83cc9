#!/usr/bin/env python3
"""Relighting against scipy.sparse at every size: plain `Ltm.relight` and the exact prepared
relighter (`PreparedRelighter`, path auto, float32) beside a scipy.sparse CSR product of the same
T, for camera sizes 32² … 2048², banded and coded, on one thread and on every core. Each line is
one (size, kind, threads): ours and the peer get the same threads (scipy.sparse on T threads
splits T's rows in T blocks of equal non-zeros; its best of 1 and T threads is the one compared).
Timed: one frame, light in, image out (the output allocated per call on both sides), medians of
`--repeat` calls; the prepared relighter's preparation is printed apart. Exactness: every output
is checked against the CSR product (relative 1e-4) before it is timed.

    .venv/bin/python bench/bench_relight_sizes.py                       # 32² … 2048², s = 6
    .venv/bin/python bench/bench_relight_sizes.py --sizes 256 1024 --terms 20
    .venv/bin/python bench/bench_relight_sizes.py --smoke               # a few seconds (CI)

The window: a grey camera (one channel) of N×N pixels under a grey light of N/4 × N/4 (at least
8), w = 9, each row s coded terms in a K = 256 dictionary learnt on a simulated slab (atoms drawn
uniformly: the least cache-friendly case), weights summing to a transmittance in [0.2, 1];
"banded" is the same T decoded (`Ltm.decode()`). One channel keeps the 2048² CSR within memory
(4.2 M rows, 340 M non-zeros, 2.7 GB); `bench_relight.py` times the RGB case.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

import vitrail

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402
from bench_relight import coded_window, csr_of_coded, learnt_atoms, sky, timed  # noqa: E402


def repeats(rows, base):
    """More calls for small frames (their times are microseconds and noisier)."""
    return int(max(base, min(200, 2e6 / max(rows, 1))))


def run_size(camera, terms, atoms, thread_counts, repeat):
    light_size = max(8, camera // 4)
    coded = coded_window(camera, light_size, terms, atoms, channels=1)
    light = np.ascontiguousarray(sky(light_size).mean(axis=2, keepdims=True))
    T = csr_of_coded(coded, 1)
    l = light.ravel()
    reps = repeats(T.shape[0], repeat)
    out = []
    for kind, ltm in (("coded", coded), ("banded", coded.decode())):
        for threads in thread_counts:
            csr = _peers.ThreadedCsr(T, threads)
            ref = (csr @ l).reshape(camera, camera, 1)
            sp_med, _ = timed(lambda: csr @ l, reps)
            sp1_med = sp_med
            if threads > 1:
                one = _peers.ThreadedCsr(T, 1)
                sp1_med, _ = timed(lambda: one @ l, reps)
            peer_ms, peer_threads = (sp_med, threads) if sp_med <= sp1_med else (sp1_med, 1)
            tol = dict(rtol=1e-4, atol=1e-5 * float(ref.max()))
            np.testing.assert_allclose(ltm.relight(light, threads=threads), ref, **tol)
            plain_med, _ = timed(lambda: ltm.relight(light, threads=threads), reps)
            prep = vitrail.PreparedRelighter(ltm, path="auto", precision="float32", threads=threads)
            np.testing.assert_allclose(prep.relight(light), ref, **tol)
            prep_med, _ = timed(lambda: prep.relight(light), reps)
            row = dict(camera=camera, light=light_size, terms=terms, kind=kind, threads=threads, rows=T.shape[0],
                       nnz=int(T.nnz), scipy_ms=peer_ms * 1e3, scipy_threads=peer_threads,
                       scipy_1thread_ms=sp1_med * 1e3, plain_ms=plain_med * 1e3, prepared_ms=prep_med * 1e3,
                       prepared_path=prep.path, plain_x_scipy=peer_ms / plain_med, prepared_x_scipy=peer_ms / prep_med)
            out.append(row)
            print(f"  {camera:>5}² {kind:<6} {threads:>2} thr | scipy {peer_ms * 1e3:9.3f} ms ({peer_threads} thr) |"
                  f" Ltm.relight {plain_med * 1e3:9.3f} ms {row['plain_x_scipy']:5.2f}x |"
                  f" prepared/{prep.path:<6} {prep_med * 1e3:9.3f} ms {row['prepared_x_scipy']:5.2f}x", flush=True)
            del prep
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128, 256, 512, 1024, 2048],
                    help="camera sizes N (N×N pixels)")
    ap.add_argument("--terms", type=int, default=6, help="coded terms a row (6: pruned recoveries)")
    ap.add_argument("--repeat", type=int, default=7, help="calls timed at the largest sizes (more at small ones)")
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    if args.smoke:
        args.sizes, args.repeat = [32, 64], 3
    T = _peers.threads(args.threads)
    thread_counts = sorted({1, T})
    atoms = learnt_atoms(side=32 if args.smoke else 64)
    ctx = _peers.context(T, "scipy")
    print(f"{_peers.context_line(ctx)} (at start)")
    print(f"grey window, light N/4, w = 9, K = {len(atoms)}, s = {args.terms}; x = scipy.sparse CSR (float32, its best"
          f" of 1 and T threads) / ours, same threads; exact paths only (float32)")
    rows = []
    for n in args.sizes:
        rows += run_size(n, args.terms, atoms, thread_counts, args.repeat)
    worst_plain = min(rows, key=lambda r: r["plain_x_scipy"])
    worst_prep = min(rows, key=lambda r: r["prepared_x_scipy"])
    v = ctx["versions"]
    for name, key, worst in (("Ltm.relight", "plain_x_scipy", worst_plain), ("prepared", "prepared_x_scipy", worst_prep)):
        print(f"{name}: slowest against scipy.sparse {worst[key]:.2f}x at {worst['camera']}² {worst['kind']},"
              f" {worst['threads']} thread(s) (vitrail {v['vitrail']}, scipy {v['scipy']});"
              f" {'never slower' if worst[key] >= 1 else 'SLOWER somewhere'} over {len(rows)} cases")
    print(f"machine load average at end: {os.getloadavg()[0]:.1f}")
    _peers.write_json(args.json, ctx, args=vars(args), load_average_end=os.getloadavg()[0], rows=rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
