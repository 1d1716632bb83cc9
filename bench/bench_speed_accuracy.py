#!/usr/bin/env python3
"""Speed against accuracy, charted: recovery (seconds per megapixel against SNR of T) and
relighting (milliseconds per frame against PSNR), with the peers measured in the same run so
every point is a ratio taken side by side on this (shared, noisy) machine.

    .venv/bin/python bench/bench_speed_accuracy.py            # -> out/bench/*.png, *.json (a few minutes)
    .venv/bin/python bench/bench_speed_accuracy.py --quick    # smaller slabs, for a smoke run

Recovery, on a simulated heterogeneous slab under Gaussian patterns with 1 % noise:
  eq. (7) `recover_banded` (P = 105 > nu) beside a per-pixel `scipy.optimize.nnls` loop on sampled
  pixels; eq. (10) `recover_sparse` at K in {64, 256} with mu rules auto / unbounded / per-pixel
  (1.1 x the true transmittance) at P = 45, beside a per-pixel SPAMS `lasso` loop (the same l1-ball
  problem, mu = the per-pixel map) on sampled pixels; eq. (12) `coupled=True` at P in {25, 45, 105}
  under independent RGB patterns. Seconds per megapixel = seconds / (camera pixels x channels / 1e6).
Relighting, on a simulated heterogeneous RGB slab and a smooth sky light: every tier (transmittance,
homogeneous, banded w = 3/5/7, coded, the full band), LOD levels 1-3 (PSNR against the box-filtered
full-resolution frame), and the PreparedRelighter paths and precisions (float32, float16, basis),
beside a scipy.sparse CSR product of the reference T. PSNR peaks at the reference frame's maximum.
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

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_nnls import window_matrix  # noqa: E402
from bench_relight import sky  # noqa: E402


def timed(fn, repeat=1):
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def snr_rows(truth_rows, est_rows):
    err = float(((truth_rows - est_rows) ** 2).sum())
    return 10 * np.log10(float((truth_rows ** 2).sum()) / max(err, 1e-300))


def sample_pixels(truth, n, rng):
    H, W, C = truth.shape[:3]
    picks = []
    while len(picks) < n:
        x, y, c = int(rng.integers(W)), int(rng.integers(H)), int(rng.integers(C))
        if truth[y, x, c].sum() > 0:
            picks.append((x, y, c))
    return picks


def recovery_points(args):
    import scipy.optimize
    import spams

    warnings.simplefilter("ignore", vitrail.VitrailWarning)
    cam, lig = (24, 12) if args.quick else (48, 24)
    g = vitrail.BandGeometry(camera_size=(cam, cam), light_size=(lig, lig), window=9)
    sample = sim.glass(g, channels=3, seed=1, paint_fraction=0.0)
    target = sim.glass(g, channels=3, seed=2, paint_fraction=0.0)
    truth = target.ltm.band()
    mpx = cam * cam * 3 / 1e6
    rng = np.random.default_rng(0)
    points = []

    def add(method, label, seconds, snr, peer=False, **kw):
        points.append(dict(method=method, label=label, s_per_mpx=seconds / mpx if not peer else seconds,
                           snr_db=snr, peer=peer, **kw))
        print(f"  {label:<34} {points[-1]['s_per_mpx']:10.2f} s/Mpx  SNR {snr:6.2f} dB")

    print(f"recovery: {g}, 3 channels, 1% noise")
    # eq. (7) and its scipy peer
    L = sim.patterns("gaussian", 105, light_size=g.light_size, channels=1, seed=3)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    sec, est = timed(lambda: vitrail.recover_banded(Y, L, g, threads=args.threads))
    add("eq7", "eq. (7) recover_banded P=105", sec, vitrail.snr(target.ltm, est), P=105)
    picks = sample_pixels(truth, args.samples, rng)
    t0 = time.perf_counter()
    ts, es = [], []
    for x, y, c in picks:
        Ln, cells = window_matrix(g, L, x, y, c)
        tau, _ = scipy.optimize.nnls(Ln.T, Y[:, y, x, c].astype(np.float64))
        row = np.zeros(81)
        row[cells] = tau
        ts.append(truth[y, x, c].ravel())
        es.append(row)
    peer_s = (time.perf_counter() - t0) / len(picks) * 1e6
    add("eq7", "scipy.optimize.nnls loop P=105", peer_s, snr_rows(np.array(ts), np.array(es)), peer=True, P=105)
    ours_rows = np.array([est.band()[y, x, c].ravel() for x, y, c in picks])
    print(f"    (ours on the same rows: {snr_rows(np.array(ts), ours_rows):.2f} dB)")

    # eq. (10): K and mu rules, P = 45; SPAMS on the per-pixel map
    L45 = sim.patterns("gaussian", 45, light_size=g.light_size, channels=1, seed=5)
    Y45 = sim.observe(target.ltm, L45, noise=0.01, seed=6)
    mu_map = (1.1 * target.transmittance).astype(np.float32)
    for K in ([64] if args.quick else [64, 256]):
        D = vitrail.learn_dictionary(sample.ltm, atoms=K, shift=0, epsilon=0.02, seed=0, epochs=4, keep_border=True)
        for rule, mu in [("auto", "auto"), ("unbounded", "unbounded"), ("per-pixel", mu_map)]:
            sec, est = timed(lambda: vitrail.recover_sparse(Y45, L45, g, D, mu=mu, shift=0, threads=args.threads))
            add("eq10", f"eq. (10) K={K} mu={rule} P=45", sec, vitrail.snr(target.ltm, est), K=K, mu=rule, P=45)
        atoms = np.asarray(D.atoms, dtype=np.float64).reshape(K, -1)
        t0 = time.perf_counter()
        ts, es = [], []
        for x, y, c in picks:
            Ln = np.zeros((81, 45))
            rows, cells = window_matrix(g, L45, x, y, c)
            Ln[cells] = rows
            A = np.asfortranarray((atoms @ Ln).T)
            yy = np.asfortranarray(Y45[:, y, x, c].astype(np.float64)[:, None])
            a = spams.lasso(yy, D=A, lambda1=float(mu_map[y, x, c]), mode=0, pos=True, numThreads=1)
            es.append(np.asarray(a.todense()).ravel() @ atoms * Ln.any(axis=1))
            ts.append(truth[y, x, c].ravel())
        peer_s = (time.perf_counter() - t0) / len(picks) * 1e6
        add("eq10", f"SPAMS lasso loop K={K} P=45", peer_s, snr_rows(np.array(ts), np.array(es)), peer=True, K=K, P=45)

    # eq. (12), several P, independent RGB patterns
    D = vitrail.learn_dictionary(sample.ltm, atoms=64, shift=0, epsilon=0.02, seed=0, epochs=4, keep_border=True)
    for P in ([45] if args.quick else [25, 45, 105]):
        Lc = sim.patterns("gaussian", P, light_size=g.light_size, channels=3, seed=7, independent_channels=True)
        Yc = sim.observe(target.ltm, Lc, noise=0.01, seed=8)
        sec, est = timed(lambda: vitrail.recover_sparse(Yc, Lc, g, D, mu="auto", coupled=True, threads=args.threads))
        # The coupled model's own-channel slot against the per-channel truth (cross-channel slots are ~0).
        own = np.stack([est.band()[:, :, c, c] for c in range(3)], axis=2)
        add("eq12", f"eq. (12) coupled K=64 P={P}", sec, snr_rows(truth, own), K=64, P=P)
    return points


def relight_points(args):
    import scipy.sparse as sp

    cam, lig = (128, 64) if args.quick else (256, 128)
    g = vitrail.BandGeometry(camera_size=(cam, cam), light_size=(lig, lig), window=9)
    slab = sim.glass(g, channels=3, material="heterogeneous", seed=3)
    ref = slab.ltm
    light = sky(lig)
    y_ref = ref.relight(light, threads=args.threads)
    peak = float(y_ref.max())

    def psnr(a, b):
        mse = float(np.mean((a.astype(np.float64) - b) ** 2))
        return float("inf") if mse == 0 else 10 * np.log10(peak ** 2 / mse)

    def frame_ms(fn, repeat=args.repeat):
        fn()
        return timed(fn, repeat)[0] * 1e3

    # scipy.sparse CSR of the reference T (rows (y, x, c), columns (v, u, c_l))
    band = ref.band()
    (Wc, Hc), (Wl, Hl), w = g.camera_size, g.light_size, g.window
    h = w // 2
    ax = ((2 * np.arange(Wc) + 1) * Wl) // (2 * Wc)
    ay = ((2 * np.arange(Hc) + 1) * Hl) // (2 * Hc)
    Y_, X_, C_, I_, J_ = np.nonzero(band)
    u = ax[X_] - h + J_
    v = ay[Y_] - h + I_
    T = sp.csr_matrix((band[Y_, X_, C_, I_, J_], (((Y_ * Wc + X_) * 3 + C_), ((v * Wl + u) * 3 + C_))),
                      shape=(Hc * Wc * 3, Hl * Wl * 3))
    lv = light.ravel()
    sp_ms = frame_ms(lambda: T @ lv)
    np.testing.assert_allclose((T @ lv).reshape(y_ref.shape), y_ref, rtol=1e-4, atol=1e-5 * peak)
    points = [dict(kind="peer", label="scipy.sparse CSR (reference T)", ms=sp_ms, psnr_db=float("inf"),
                   mbytes=(T.data.nbytes + T.indices.nbytes + T.indptr.nbytes) / 1e6)]
    print(f"\nrelighting: {g}, 3 channels, smooth sky light; scipy.sparse {sp_ms:.2f} ms/frame ({T.nnz} non-zeros)")

    def add(kind, label, ms, q, nbytes, **kw):
        points.append(dict(kind=kind, label=label, ms=ms, psnr_db=q, mbytes=nbytes / 1e6, ratio_vs_scipy=sp_ms / ms, **kw))
        print(f"  {label:<32} {ms:8.2f} ms  {sp_ms / ms:6.2f}x scipy  PSNR {q:7.2f} dB  {nbytes / 1e6:8.2f} MB")

    # tiers
    train = sim.glass(g.__class__(camera_size=(64, 64), light_size=(32, 32), window=9), channels=1,
                      material="heterogeneous", seed=11).ltm
    D = vitrail.learn_dictionary(train, atoms=128, shift=0, epsilon=0.02, seed=0, epochs=6, keep_border=True)
    tiers = [("transmittance", vitrail.fit_transmittance(ref)), ("homogeneous", vitrail.fit_homogeneous(ref))]
    tiers += [(f"banded w={k}", vitrail.fit_banded(ref, k)) for k in (3, 5, 7)]
    tiers += [("coded (s<=8)", vitrail.fit_coded(ref, D, epsilon=0.02, max_nonzeros=8)), ("banded w=9 (reference)", ref)]
    out = np.empty_like(y_ref)
    for name, model in tiers:
        # Each tier through the relighter the cost model picks for it (exact paths, float32).
        r = vitrail.PreparedRelighter(model, precision="float32", threads=args.threads)
        ms = frame_ms(lambda: r.relight(light, out))
        add("tier", f"{name} [{r.path}]", ms, psnr(y_ref, r.relight(light)), model.nbytes)
    # levels
    pyr = vitrail.lod_pyramid(ref, levels=4)
    for k in range(1, 4):
        lk = vitrail.pool_light(light, k)
        box = y_ref
        for _ in range(k):
            H, W, C = box.shape
            box = box.reshape(H // 2, 2, W // 2, 2, C).mean(axis=(1, 3))
        r = vitrail.PreparedRelighter(pyr[k], precision="float32", threads=args.threads)
        ms = frame_ms(lambda: r.relight(lk))
        mse = float(np.mean((box - r.relight(lk)) ** 2))
        add("level", f"LOD level {k} ({pyr[k].geometry.camera_size[0]}px, w={pyr[k].geometry.window})", ms,
            10 * np.log10(peak ** 2 / mse), pyr[k].nbytes, level=k)
    # fast paths and precisions, on the coded tier
    coded = tiers[-2][1]
    y_coded = coded.relight(light)
    for path, precision, tol in [("band", "float32", 0), ("band", "float16", 0), ("planes", "float32", 0),
                                 ("basis", "float32", 0.01), ("basis", "float16", 0.01), ("basis", "float16", 0.05)]:
        r = vitrail.PreparedRelighter(coded, path=path, precision=precision, basis_tolerance=tol, threads=args.threads)
        out = np.empty_like(y_ref)
        ms = frame_ms(lambda: r.relight(light, out))
        # PSNR against the coded tier's own frame: what the layout and precision lose.
        label = f"coded via {path} {precision}" + (f" tol {tol}" if tol else "") + " (vs codes)"
        add("path", label, ms, psnr(y_coded, out), r.nbytes, psnr_vs_reference=psnr(y_ref, out))
    return points


def chart(rec, rel, outdir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    styles = {"eq7": ("o", "C0"), "eq10": ("s", "C1"), "eq12": ("^", "C2")}
    for p in rec:
        m, col = styles[p["method"]]
        ax.scatter(p["s_per_mpx"], p["snr_db"], marker=m, color="white" if p["peer"] else col, edgecolors=col, s=60, zorder=3)
        ax.annotate(p["label"], (p["s_per_mpx"], p["snr_db"]), fontsize=7, xytext=(4, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("seconds per megapixel (pixel-channels), this machine, same run")
    ax.set_ylabel("SNR of T (dB)")
    ax.set_title("Recovery: speed against accuracy (open markers: peers on sampled pixels)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "recovery_speed_accuracy.png"), dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 5.5))
    colors = {"peer": "k", "tier": "C0", "level": "C2", "path": "C3"}
    cap = max(p["psnr_db"] for p in rel if np.isfinite(p["psnr_db"])) + 10
    for i, p in enumerate(rel):
        q = p["psnr_db"] if np.isfinite(p["psnr_db"]) else cap
        ax.scatter(p["ms"], q, color=colors[p["kind"]], s=50, zorder=3, marker="*" if p["kind"] == "peer" else "o")
        ax.annotate(p["label"], (p["ms"], q), fontsize=7, xytext=(4, 3 + 8 * (i % 3) - 8), textcoords="offset points",
                    color=colors[p["kind"]])
    ax.axhline(cap, color="0.7", lw=0.8, ls=":")
    ax.text(ax.get_xlim()[0], cap, " exact (inf)", fontsize=7, va="bottom", color="0.4")
    ax.set_xscale("log")
    ax.set_xlabel("milliseconds per frame, this machine, same run")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title("Relighting: tiers (blue) and LOD levels (green) vs the reference frame;\n"
                 "fast paths (red) vs the coded frame; scipy.sparse of the reference T (star)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "relight_speed_accuracy.png"), dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=150, help="pixel-channels solved by each per-pixel peer")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rec = recovery_points(args)
    rel = relight_points(args)
    chart(rec, rel, args.out)
    with open(os.path.join(args.out, "speed_accuracy.json"), "w") as f:
        json.dump(dict(recovery=rec, relight=rel), f, indent=1, default=float)
    print(f"\nwrote {args.out}/recovery_speed_accuracy.png, {args.out}/relight_speed_accuracy.png, speed_accuracy.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
