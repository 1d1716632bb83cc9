#!/usr/bin/env python3
"""Benchmark of eq. (10) at the recovery level: vitrail.recover_sparse beside a per-pixel
SPAMS loop (`spams.lasso(y, D=L_n^T D^T, lambda1=mu, mode=0, pos=True)`, the same l1-ball
problem) on the same slab, patterns, dictionary and per-pixel mu, in the same run, with the same
cores: ours on T threads, the SPAMS loop on T worker processes (numThreads=1 each: one lasso per
call, each pixel its own design; the pool's start-up is not timed).

Timed: ours end to end (Y, L -> coded LTM), by default (solves, then pruning and refit to compact
codes) and with prune=False (the solves alone); SPAMS end to end (L_n and its design L_n^T D^T built
in numpy, then solved) and solve only (the designs built beforehand). Printed: the throughputs,
their ratios, the SNR of T over the rows SPAMS solved for both, and the objectives.

    .venv/bin/python bench/bench_sparse.py --atoms 256 --patterns 138
    .venv/bin/python bench/bench_sparse.py --atoms 1024 --patterns 138 --samples 100
    .venv/bin/python bench/bench_sparse.py --scale          # the Rose window's problem (below)
    .venv/bin/python bench/bench_sparse.py --scale --illumination gaussian   # same, Gaussian patterns
    .venv/bin/python bench/bench_sparse.py --smoke          # a few seconds (CI)

--scale is the cathedral-scale problem: K = 1024 atoms learnt on a second slab, P = 138
natural-light frames, window 9, delta = 0, 4.37 camera pixels per light pixel per axis (the Rose
window's ratio), 128^2 camera pixels. Ours is also timed with working_set=False (every solve over
all K atoms, the solver before column generation): same certified optimum, the objectives and SNR
printed side by side. With `--illumination gaussian` the same problem under P = 138 Gaussian
patterns (the glass and dictionary stay the scale problem's).

mu is the same map for both: 1.1 x the simulated transmittance (the benchmark compares
solvers on identical problems; `mu="auto"` is the library's truth-free rule).
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

import vitrail
import vitrail.simulate as sim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402
from bench_nnls import window_matrix  # noqa: E402


def design(g, L, atoms, x, y, c):
    """(L_n as 81 x P with zero rows off the plane, the P x K design L_n^T D^T of eq. (10))."""
    Ln = np.zeros((g.window ** 2, L.shape[0]))
    rows, cells = window_matrix(g, L, x, y, c)
    Ln[cells] = rows
    return Ln, np.asfortranarray((atoms @ Ln).T)


def lasso(A, y, mu):
    import spams

    a = spams.lasso(np.asfortranarray(y[:, None]), D=A, lambda1=float(mu), mode=0, pos=True, numThreads=1)
    return np.asarray(a.todense()).ravel()


# The peer, in each worker process: the data once (setup), then chunks of sampled pixel-channels.
def peer_setup(Y, L, g, atoms, mu, picks):
    problems = [(design(g, L, atoms, x, y, c)[1], Y[:, y, x, c].astype(np.float64), mu[y, x, c]) for x, y, c in picks]
    return dict(Y=Y, L=L, g=g, atoms=atoms, mu=mu, picks=picks, problems=problems)


def peer_end_to_end(state, chunk):
    """L_n and the design built, then solved."""
    out = []
    for i in chunk:
        x, y, c = state["picks"][i]
        _, A = design(state["g"], state["L"], state["atoms"], x, y, c)
        out.append(lasso(A, state["Y"][:, y, x, c].astype(np.float64), state["mu"][y, x, c]))
    return out


def peer_solve_only(state, chunk):
    """The designs built beforehand (in setup): the solves alone."""
    return [lasso(*state["problems"][i]) for i in chunk]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=32)
    ap.add_argument("--light", type=int, default=16)
    ap.add_argument("--atoms", type=int, default=256)
    ap.add_argument("--patterns", type=int, default=138)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--samples", type=int, default=400, help="pixel-channels solved by SPAMS")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each timing (median reported)")
    ap.add_argument("--illumination", choices=["gaussian", "natural"], default=None,
                    help="controlled Gaussian patterns (the default), or natural-light frames "
                         "(sim.natural_illumination; the default of --scale)")
    ap.add_argument("--scale", action="store_true", help="the cathedral-scale problem (see above)")
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    if args.scale:
        # The Rose window's problem; the light is its sky frames unless --illumination says.
        args.camera, args.atoms, args.patterns = 128, 1024, 138
        args.illumination = args.illumination or "natural"
        args.light = int(round(args.camera / 4.37))
        args.samples = min(args.samples, 200)
    args.illumination = args.illumination or "gaussian"
    if args.smoke:
        args.camera, args.light, args.atoms, args.samples, args.repeats = 16, 8, 32, 40, 1
    T = _peers.threads(args.threads)

    warnings.simplefilter("ignore", vitrail.VitrailWarning)
    g = vitrail.BandGeometry(camera_size=(args.camera,) * 2, light_size=(args.light,) * 2, window=9)
    material = "heterogeneous" if args.scale else "default"
    target = sim.glass(g, channels=3, seed=2, **({"material": material} if args.scale else {}))
    if args.scale:
        # As bench_scale.py: K atoms learnt on a second slab of the same material, no shifts.
        side = 128
        gs = vitrail.BandGeometry(camera_size=(side, side), light_size=(side // 4, side // 4), window=9)
        sample = sim.glass(gs, channels=3, material=material, seed=1)
        D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=0, epsilon=0.02, seed=0, epochs=4)
    else:
        sample = sim.glass(g, channels=3, seed=1)
        D = vitrail.learn_dictionary(sample.ltm, atoms=args.atoms, shift=1, epsilon=0.02, seed=0, epochs=4)
    if args.illumination == "natural":
        frames = sim.natural_illumination(g.light_size, frames=args.patterns, seed=3)
        L = np.asarray(frames[0] if isinstance(frames, tuple) else frames, np.float32)
    else:
        L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=3)
    Y = sim.observe(target.ltm, L, noise=args.noise, seed=4)
    mu = (1.1 * target.transmittance).astype(np.float32)
    atoms = D.atoms.reshape(len(D.atoms), -1).astype(np.float64)  # K x nu
    n_pc = args.camera * args.camera * 3
    rng = np.random.default_rng(0)
    truth = target.ltm.band()
    picks = []
    while len(picks) < args.samples:
        x, y, c = int(rng.integers(args.camera)), int(rng.integers(args.camera)), int(rng.integers(3))
        if truth[y, x, c].sum() > 0:
            picks.append((x, y, c))

    def ours(prune, working_set=True):
        return vitrail.recover_sparse(Y, L, g, D, mu=mu, shift=0, threads=T, prune=prune, working_set=working_set)

    with _peers.PeerPool(T, peer_setup, (Y, L, g, atoms, mu, picks)) as pool:
        ctx = _peers.context(T, "spams")
        ours_s, est = _peers.median_time(lambda: ours(True), args.repeats)
        solves_s, full = _peers.median_time(lambda: ours(False), args.repeats)
        whole_s, whole = _peers.median_time(lambda: ours(False, working_set=False), args.repeats)
        e2e_s, (codes, _) = _peers.median_time(lambda: pool.map(peer_end_to_end, range(len(picks))), args.repeats)
        solve_s, _ = _peers.median_time(lambda: pool.map(peer_solve_only, range(len(picks))), args.repeats)
        startup_s = pool.startup_s
    n = len(picks)
    rate = dict(ours=n_pc / ours_s, ours_solves=n_pc / solves_s, ours_whole_dictionary=n_pc / whole_s,
                spams=n / e2e_s, spams_solve=n / solve_s)

    def fit(ltm):  # sum of squared residuals over every pixel-channel: the objective both solvers certify
        return float(np.sum((Y.astype(np.float64) - ltm.relight_stack(L).astype(np.float64)) ** 2))

    fit_ws, fit_whole = fit(full), fit(whole)
    est, full, whole = est.band(), full.band(), whole.band()
    err_ours = err_full = err_whole = err_spams = sig = 0.0
    obj_ours, obj_spams = [], []
    for (x, y, c), a in zip(picks, codes):
        Ln, A = design(g, L, atoms, x, y, c)
        tau = a @ atoms
        inside = Ln.any(axis=1)
        t = truth[y, x, c].ravel() * inside
        sig += t @ t
        err_spams += ((tau * inside - t) ** 2).sum()
        err_ours += ((est[y, x, c].ravel() - t) ** 2).sum()
        err_full += ((full[y, x, c].ravel() - t) ** 2).sum()
        err_whole += ((whole[y, x, c].ravel() - t) ** 2).sum()
        r = Y[:, y, x, c].astype(np.float64)
        obj_spams.append(float(np.sum((A @ a - r) ** 2)))
        obj_ours.append(float(np.sum((Ln.T @ full[y, x, c].ravel() - r) ** 2)))
    ex = (np.array(obj_ours) - np.array(obj_spams)) / np.maximum(np.array(obj_spams), 1e-30)
    snr_ours, snr_full, snr_whole, snr_spams = (10 * np.log10(sig / e) for e in (err_ours, err_full, err_whole, err_spams))
    truth_all = truth.astype(np.float64)
    snr_all = {name: 10 * np.log10(np.sum(truth_all ** 2) / np.sum((b - truth_all) ** 2))
               for name, b in (("working_set", full), ("whole_dictionary", whole))}

    v = ctx["versions"]
    print(f"eq. (10) benchmark: {g}, K = {args.atoms}, P = {args.patterns} {args.illumination} frames,"
          f" {args.noise:.0%} noise, mu = 1.1 x transmittance")
    print(f"  {_peers.context_line(ctx)}")
    print(f"  vitrail.recover_sparse, {T} threads, end to end (Y, L -> compact codes): {rate['ours']:10,.0f}"
          f" pixel-channels/s (median of {args.repeats}: {ours_s:.2f} s for {n_pc})")
    print(f"  vitrail.recover_sparse, {T} threads, prune=False (solves, no compaction): {rate['ours_solves']:10,.0f}"
          f" pixel-channels/s ({solves_s:.2f} s)")
    print(f"  vitrail.recover_sparse, {T} threads, prune=False, working_set=False (every solve over all K atoms):"
          f" {rate['ours_whole_dictionary']:10,.0f} pixel-channels/s ({whole_s:.2f} s): the working set is"
          f" {whole_s / solves_s:.2f}x faster; fit (sum of squared residuals) {fit_ws:.6e} vs {fit_whole:.6e},"
          f" SNR of T over all rows {snr_all['working_set']:.2f} vs {snr_all['whole_dictionary']:.2f} dB")
    print(f"  where the time goes (ours, end to end {ours_s:.2f} s): solves {solves_s:.2f} s, pruning and refit"
          f" {max(0.0, ours_s - solves_s):.2f} s")
    print(f"  spams.lasso loop, {T} processes x numThreads=1, end to end (L_n D built + solved): {rate['spams']:10,.0f}"
          f" pixel-channels/s (median of {args.repeats}: {e2e_s:.2f} s for {len(picks)} sampled)")
    print(f"  spams.lasso loop, {T} processes x numThreads=1, solve only (designs built beforehand):"
          f" {rate['spams_solve']:10,.0f} pixel-channels/s (pool start-up {startup_s:.2f} s, not timed)")
    print(f"  ratio vitrail {v['vitrail']} / SPAMS {v['SPAMS']} (numpy {v['numpy']}), {T} threads each:"
          f" {rate['ours'] / rate['spams']:.1f}x end to end,"
          f" {rate['ours_solves'] / rate['spams_solve']:.1f}x solves only (ours prune=False against SPAMS solve only)")
    print(f"  SNR of T on those rows: ours {snr_ours:.2f} dB (compact codes), {snr_full:.2f} dB (prune=False),"
          f" SPAMS {snr_spams:.2f} dB")
    print(f"  objective (ours prune=False) vs SPAMS: median relative difference {np.median(ex):+.2e}"
          f" (negative: ours lower); ours lower by >1e-3 on {int((ex < -1e-3).sum())}/{len(ex)}, higher by >1e-3 on {int((ex > 1e-3).sum())}")
    _peers.write_json(args.json, ctx, args=vars(args), geometry=str(g), pixel_channels=n_pc, samples=len(picks),
                      rates=rate, ratio=rate["ours"] / rate["spams"],
                      working_set_speedup=whole_s / solves_s, fit_working_set=fit_ws, fit_whole_dictionary=fit_whole,
                      snr_all_rows_db=snr_all, snr_whole_dictionary_db=snr_whole,
                      ratio_solves=rate["ours_solves"] / rate["spams_solve"], pool_startup_s=startup_s,
                      snr_ours_db=snr_ours, snr_ours_unpruned_db=snr_full, snr_spams_db=snr_spams,
                      median_objective_difference=float(np.median(ex)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
