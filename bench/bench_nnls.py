#!/usr/bin/env python3
"""Benchmark of eq. (7): VITRAIL's recovery beside a per-pixel scipy.optimize.nnls loop on the
same problems, in the same run, with the same cores: ours on T threads, scipy's loop on T worker
processes (the sampled pixel-channels split in chunks; the pool's start-up is not timed).

Timed: ours end to end (Y, L -> LTM: window Grams, solves, writing the band); scipy end to end
(each L_n built from L in numpy, then solved) and solve only (the L_n built beforehand). Printed:
the throughputs (pixel-channels per second), their ratios, and the objective values of both on
the pixel-channels scipy solved.

    .venv/bin/python bench/bench_nnls.py                 # 128² camera / 64² light / 9×9 / P = 105
    .venv/bin/python bench/bench_nnls.py --camera 64 --light 32 --samples 300 --threads 1
    .venv/bin/python bench/bench_nnls.py --smoke         # a few seconds (CI)

These machines are shared and noisy: quote the ratio and medians, not absolute times.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import scipy.optimize

import vitrail
import vitrail.simulate as sim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402


def window_matrix(g: vitrail.BandGeometry, L: np.ndarray, x: int, y: int, c: int):
    """L_n (cells on the plane × P) for camera pixel (x, y), built independently in numpy."""
    w = g.window
    h = w // 2
    ax, ay = g.anchor(x, y)
    Wl, Hl = g.light_size
    rows, cells = [], []
    for i in range(w):
        for j in range(w):
            u, v = ax - h + j, ay - h + i
            if 0 <= u < Wl and 0 <= v < Hl:
                rows.append(L[:, v, u, c if L.shape[3] > 1 else 0])
                cells.append(i * w + j)
    return np.array(rows, dtype=np.float64), cells


def nnls(Ln, yn):
    return scipy.optimize.nnls(Ln.T, yn, maxiter=50 * Ln.shape[0])


# The peer, in each worker process: the data once (setup), then chunks of sampled pixel-channels.
def peer_setup(Y, L, g, picks):
    problems = [(window_matrix(g, L, x, y, c)[0], Y[:, y, x, c].astype(np.float64)) for x, y, c in picks]
    return dict(Y=Y, L=L, g=g, picks=picks, problems=problems)


def peer_end_to_end(state, chunk):
    """L_n built from L, then solved."""
    Y, L, g = state["Y"], state["L"], state["g"]
    out = []
    for i in chunk:
        x, y, c = state["picks"][i]
        Ln, _ = window_matrix(g, L, x, y, c)
        out.append(nnls(Ln, Y[:, y, x, c].astype(np.float64)))
    return out


def peer_solve_only(state, chunk):
    """L_n built beforehand (in setup): the solves alone."""
    return [nnls(*state["problems"][i]) for i in chunk]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=128)
    ap.add_argument("--light", type=int, default=64)
    ap.add_argument("--window", type=int, default=9)
    ap.add_argument("--patterns", type=int, default=105)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--samples", type=int, default=2000, help="pixel-channels solved by the scipy loop")
    ap.add_argument("--illumination", choices=["gaussian", "natural"], default="gaussian",
                    help="controlled Gaussian patterns, or natural-light frames (sim.natural_illumination, "
                         "coloured: one Gram per window and channel; ill-conditioned windows)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each timing (median reported)")
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    if args.smoke:
        args.camera, args.light, args.samples, args.repeats = 32, 16, 100, 1
    T = _peers.threads(args.threads)

    g = vitrail.BandGeometry(camera_size=(args.camera, args.camera), light_size=(args.light, args.light),
                             window=args.window)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=3).ltm
    if args.illumination == "natural":
        frames = sim.natural_illumination(g.light_size, frames=args.patterns, seed=4)
        L = np.ascontiguousarray(frames[0] if isinstance(frames, tuple) else frames, dtype=np.float32)
    else:
        L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=4)
    Y = sim.observe(truth, L, noise=args.noise, seed=5)
    C = Y.shape[3]
    n_pc = args.camera * args.camera * C
    rng = np.random.default_rng(0)
    picks = [(int(rng.integers(args.camera)), int(rng.integers(args.camera)), int(rng.integers(C)))
             for _ in range(args.samples)]

    with _peers.PeerPool(T, peer_setup, (Y, L, g, picks)) as pool:
        ctx = _peers.context(T, "scipy")
        ours_s, ltm = _peers.median_time(lambda: vitrail.recover_banded(Y, L, g, threads=T), args.repeats)
        e2e_s, solved = _peers.median_time(lambda: pool.map(peer_end_to_end, range(len(picks))), args.repeats)
        solve_s, _ = _peers.median_time(lambda: pool.map(peer_solve_only, range(len(picks))), args.repeats)
        startup_s = pool.startup_s
    solved = solved[0]
    ours_rate, e2e_rate, solve_rate = n_pc / ours_s, len(picks) / e2e_s, len(picks) / solve_s

    band = ltm.band()
    excess, worse = [], 0
    for (x, y, c), (tau, rnorm) in zip(picks, solved):
        Ln, cells = window_matrix(g, L, x, y, c)
        ours = band[y, x, c].reshape(-1)[cells].astype(np.float64)
        r_ours = float(np.linalg.norm(Ln.T @ ours - Y[:, y, x, c].astype(np.float64)))
        excess.append((r_ours ** 2 - rnorm ** 2) / max(rnorm ** 2, 1e-30))
        worse += r_ours > rnorm * (1 + 1e-4)

    md = ltm.metadata
    v = ctx["versions"]
    print(f"eq. (7) benchmark: {g}, P = {args.patterns}, C = {C}, {args.noise:.0%} noise")
    print(f"  {_peers.context_line(ctx)}")
    print(f"  vitrail.recover_banded, {T} threads, end to end (Y, L -> LTM): {ours_rate:,.0f} pixel-channels/s"
          f" (median of {args.repeats}: {ours_s:.3f} s for {n_pc};"
          f" {md['grams']} Grams shared by {md['solves']} solves)")
    print(f"  scipy.optimize.nnls loop, {T} processes, end to end (L_n built + solved): {e2e_rate:,.0f}"
          f" pixel-channels/s (median of {args.repeats}: {e2e_s:.3f} s for {len(picks)} sampled)")
    print(f"  scipy.optimize.nnls loop, {T} processes, solve only (L_n built beforehand): {solve_rate:,.0f}"
          f" pixel-channels/s (pool start-up {startup_s:.2f} s, not timed)")
    print(f"  ratio vitrail {v['vitrail']} / scipy {v['scipy']} (numpy {v['numpy']}), {T} threads each:"
          f" {ours_rate / e2e_rate:.1f}x end to end, {ours_rate / solve_rate:.1f}x against scipy's solve only")
    print(f"  objective (squared residual) vs scipy: median relative excess {np.median(excess):+.2e},"
          f" max {np.max(excess):+.2e}; ours worse by >1e-4 on {worse}/{len(picks)}")
    print(f"  solver status: {md['solver_failures']} of {md['solves']} solves above the KKT tolerance"
          f" (max relative KKT violation {md['max_kkt_violation']:.2e}); {md['fallbacks']} fallbacks")
    print(f"  SNR of T: {vitrail.snr(truth, ltm):.2f} dB")
    _peers.write_json(args.json, ctx, args=vars(args), geometry=str(g), pixel_channels=n_pc, samples=len(picks),
                      ours_s=ours_s, ours_rate=ours_rate, scipy_rate=e2e_rate, scipy_solve_rate=solve_rate,
                      ratio=ours_rate / e2e_rate, ratio_solve_only=ours_rate / solve_rate, pool_startup_s=startup_s,
                      median_excess=float(np.median(excess)), max_excess=float(np.max(excess)), worse=int(worse),
                      solver_failures=md["solver_failures"], max_kkt_violation=md["max_kkt_violation"],
                      snr_db=vitrail.snr(truth, ltm))
    return 0


if __name__ == "__main__":
    sys.exit(main())
