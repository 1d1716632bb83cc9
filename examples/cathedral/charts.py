"""The demo's charts (matplotlib, Agg): the time lapse and what screening made of it, the
recovered window against the truth, relighting quality per frame, the dictionary's atoms, and
the speed-accuracy charts of the model tiers (bench/bench_speed_accuracy.py, at a small size)."""
from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np

import vitrail


REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _display(img, level):
    x = np.clip(np.asarray(img, np.float64) / max(level, 1e-12), 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def timelapse_chart(out: str, timelapse: dict, screening: dict) -> str:
    plt = _plt()
    m = np.asarray(timelapse["mean_radiance"], float)
    idx = np.arange(len(m))
    reasons = {int(k): v for k, v in screening["reasons"].items()}
    should = {int(k): v for k, v in screening["should_go"].items()}
    fig, ax = plt.subplots(figsize=(10, 3.6), dpi=120)
    ax.semilogy(idx, np.maximum(m, 1e-8), "-", color="0.75", lw=1, zorder=1)
    kept = [i for i in idx if i not in reasons]
    ax.scatter(kept, np.maximum(m[kept], 1e-8), s=10, color="0.35", label="kept", zorder=2)
    colours = {"dark": "tab:blue", "night": "tab:blue", "sun_behind": "tab:orange", "saturated": "tab:red",
               "duplicate": "tab:purple"}
    for reason in sorted(set(reasons.values())):
        sel = [i for i, r in reasons.items() if r == reason]
        ax.scatter(sel, np.maximum(m[sel], 1e-8), s=28, color=colours.get(reason.split(":")[0], "tab:red"),
                   label=f"rejected: {reason} ({len(sel)})", zorder=3)
    planted = [i for i in should]
    ax.scatter(planted, np.maximum(m[planted], 1e-8), s=80, facecolors="none", edgecolors="k", lw=0.8,
               label="should go (planted or night / sun behind)", zorder=4)
    ax.set_xlabel("time-lapse frame")
    ax.set_ylabel("mean radiance behind the window")
    ax.set_title(f"Screening: {screening['rejected']} of {len(m)} frames rejected, "
                 f"{len(screening['found'])}/{len(should)} that should go found, {len(screening['extra'])} extra")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    path = os.path.join(out, "timelapse_screening.png")
    fig.savefig(path)
    plt.close(fig)
    return path


def recovery_chart(out: str, truth, ltm, sky_frames: Dict[str, np.ndarray], results: dict) -> str:
    """Truth and recovered window relit under the floodlight and under two skies, with |error|."""
    plt = _plt()
    H_l, W_l = truth.geometry.light_size[1], truth.geometry.light_size[0]
    lights = [("floodlight", np.ones((H_l, W_l, 3), np.float32))]
    for name, stack in list(sky_frames.items())[:1]:
        lights.append((f"{name}, frame 1", stack[0]))
        lights.append((f"{name}, frame {len(stack)}", stack[-1]))
    fig, axes = plt.subplots(3, len(lights), figsize=(2.6 * len(lights), 7.4), dpi=120, squeeze=False)
    for j, (name, light) in enumerate(lights):
        ref, img = truth.relight(light), ltm.relight(light)
        level = float(np.percentile(ref, 99.5))
        axes[0, j].imshow(_display(ref, level))
        axes[0, j].set_title(f"truth: {name}", fontsize=7)
        axes[1, j].imshow(_display(img, level))
        axes[1, j].set_title(f"recovered: PSNR {vitrail.psnr(img, ref):.1f} dB", fontsize=7)
        err = np.abs(img - ref).mean(axis=2)
        axes[2, j].imshow(err / max(level, 1e-12), cmap="magma", vmin=0, vmax=0.2)
        axes[2, j].set_title("|error| / level (0..0.2)", fontsize=7)
        for i in range(3):
            axes[i, j].axis("off")
    rec = results["recovery"]
    fig.suptitle(f"Recovered window: SNR of T {rec['snr_db']:.1f} dB from {rec['frames_used']} natural frames", fontsize=9)
    fig.tight_layout()
    path = os.path.join(out, "recovery.png")
    fig.savefig(path)
    plt.close(fig)
    return path


def relight_chart(out: str, truth, ltm, sky_frames: Dict[str, np.ndarray]) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.4), dpi=120)
    for name, stack in sky_frames.items():
        ps = [vitrail.psnr(ltm.relight(s), truth.relight(s)) for s in stack]
        ax.plot(np.arange(1, len(ps) + 1), ps, "o-", ms=3, label=name)
    ax.set_xlabel("animation frame (time of day)")
    ax.set_ylabel("PSNR of the relit window (dB)")
    ax.set_title("Relighting under the sky behind each window")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(out, "relight_psnr.png")
    fig.savefig(path)
    plt.close(fig)
    return path


def atoms_chart(out: str, atoms: np.ndarray) -> str:
    plt = _plt()
    K, w, _ = atoms.shape
    cols = int(np.ceil(np.sqrt(K)))
    rows = int(np.ceil(K / cols))
    pad = 1
    m = np.ones((rows * (w + pad) + pad, cols * (w + pad) + pad), np.float32)
    for k in range(K):
        r, c = divmod(k, cols)
        m[pad + r * (w + pad): pad + r * (w + pad) + w, pad + c * (w + pad): pad + c * (w + pad) + w] = \
            atoms[k] / max(float(atoms[k].max()), 1e-12)
    path = os.path.join(out, "dictionary_atoms.png")
    plt.imsave(path, np.kron(m, np.ones((4, 4), np.float32)), cmap="magma")
    return path


def demo_charts(p, cfg, results: Dict[str, dict]) -> List[str]:
    out = p.path("charts")
    truth = vitrail.load(p.path("stages", "truth.exr"))
    ltm = vitrail.load(p.path("window.exr"))
    skies = dict(np.load(p.path("stages", "skies.npz")))
    written = [timelapse_chart(out, results["timelapse"], results["screening"]),
               recovery_chart(out, truth, ltm, skies, results),
               relight_chart(out, truth, ltm, skies),
               atoms_chart(out, np.load(p.path("stages", "atoms.npy")))]
    return written


def tier_charts(out: str, args: str = "--quick", timeout: float = 600.0) -> Tuple[List[str], Optional[str]]:
    """Speed-accuracy charts of the model tiers: runs bench/bench_speed_accuracy.py (``args``: its
    size options) into ``out/tiers`` and copies its PNGs into ``out`` as ``tiers_*.png``.

    Returns (charts written, None) or ([], why not): the charts are another part's work, so a
    missing benchmark, a failure or a run past ``timeout`` seconds is reported, not fatal.
    ``args == "none"`` skips them."""
    if args.strip() == "none":
        return [], "skipped (--tier-charts none)"
    script = os.path.join(REPO, "bench", "bench_speed_accuracy.py")
    if not os.path.isfile(script):
        return [], f"{os.path.relpath(script, REPO)} is not in this tree"
    work = os.path.join(out, "tiers")
    os.makedirs(work, exist_ok=True)
    cmd = [sys.executable, script, "--out", work] + args.split()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(vitrail.__path__[0])] +
                                        [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return [], f"bench_speed_accuracy.py ran past {timeout:.0f} s"
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no output)"]
        return [], f"bench_speed_accuracy.py failed ({r.returncode}): {tail[0]}"
    written = []
    for png in sorted(glob.glob(os.path.join(work, "*.png"))):
        dst = os.path.join(out, "tiers_" + os.path.basename(png))
        shutil.copyfile(png, dst)
        written.append(dst)
    return written, None if written else "bench_speed_accuracy.py wrote no PNG"
