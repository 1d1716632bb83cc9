"""summary.md and summary.json: every figure the demo measured, each with what was measured."""
from __future__ import annotations

import json
import math
import os
import platform
import time
from typing import Dict, List


def _f(x, fmt="{:.2f}"):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def figures(cfg, r: Dict[str, dict]) -> List[dict]:
    """The measured figures: name, value, unit, and what exactly was measured."""
    d, t, s, rec, rl, rn = (r[k] for k in ("dictionary", "timelapse", "screening", "recovery", "relight", "render"))
    out = [
        dict(name="dictionary_eq10_snr", value=d["eq10_snr_db"], unit="dB",
             what=f"SNR of T on a held-out slab of the same glass ({d.get('test_geometry', '')}), eq. (10) in the {d['atoms']}-atom dictionary, "
                  f"{d['test_patterns']} Gaussian patterns (< nu = {d['nu']}), {cfg.noise:.0%} noise"),
        dict(name="dictionary_eq7_snr", value=d["eq7_snr_db"], unit="dB",
             what="the same data solved by eq. (7) (NNLS, no dictionary): the dictionary's gain is the difference"),
        dict(name="dictionary_learn_seconds", value=d["learn_seconds"], unit="s",
             what=f"Algorithm 1 on {d['training_ltfs']} LTFs of the sample slab ({d['sample_geometry']})"),
        dict(name="timelapse_frames", value=t["frames"], unit="frames",
             what=f"time lapse over {cfg.days} days behind a south window, HDRI '{t['hdri']}', {len(t['planted'])} planted bad "
                  f"frames; observed with {cfg.noise:.0%} Gaussian noise relative to each frame's RMS (each frame exposed for itself)"),
        dict(name="timelapse_condition_number", value=float(max(t.get("window_condition_number_median", {}).values() or [float("nan")])),
             unit="", what=f"median condition number of the 9x9 window Grams L_n L_n^T of the time lapse, worst channel "
                           f"(per channel: { {k: float(f'{v:.3g}') for k, v in t.get('window_condition_number_median', {}).items()} })"),
        dict(name="screening_rejected", value=s["rejected"], unit="frames",
             what=f"frames rejected by vitrail.screen_frames: {s['reasons']}"),
        dict(name="screening_found", value=len(s["found"]), unit="frames",
             what=f"of the {len(s['should_go'])} that should go (planted, or night / sun behind by the schedule): "
                  f"missed {s['missed']}, extra {s.get('extra_detail', s['extra'])}"),
        dict(name="recovery_snr", value=rec["snr_db"], unit="dB",
             what=f"SNR of the recovered window's T against the truth, eq. (10), {rec['frames_used']} screened natural "
                  f"frames, {'tiled' if rec['tiled'] else 'whole'} recovery (tile {rec['tile']}). Low by design: skies "
                  f"vary in few directions (see timelapse_condition_number), so T's unseen directions stay unknown, "
                  f"while what skies see of T is recovered (relight_psnr_mean)"),
        dict(name="recovery_seconds", value=rec["seconds"], unit="s",
             what=f"wall time of the recovery ({_f(rec['pixel_channels_per_second'], '{:,.0f}')} pixel-channels/s)"),
        dict(name="file_bytes", value=rec["file_bytes"], unit="bytes",
             what=f"window.exr ({rec['kind']}); a float32 banded T would take {rec['banded_float32_bytes']:,} bytes"),
        dict(name="file_bytes_per_pixel", value=rec["bytes_per_pixel"], unit="bytes/camera pixel",
             what="window.exr size over the camera pixels (3 channels)"),
        dict(name="relight_psnr_mean", value=rl["psnr_db_mean"], unit="dB",
             what=f"PSNR of the recovered window relit under the sky behind each of the 5 windows, every frame "
                  f"({rl['relit_images']} images; min {_f(rl['psnr_db_min'])}, max {_f(rl['psnr_db_max'])})"),
        dict(name="relight_floodlight_psnr", value=rl["floodlight_psnr_db"], unit="dB",
             what="PSNR of the recovered window under a uniform white floodlight"),
    ]
    tiers = rl.get("tiers")
    if tiers:
        counts = ", ".join(f"{n} {k}" for k, n in tiers["counts"].items() if n)
        out += [
            dict(name="tier_tiles", value=sum(tiers["counts"].values()), unit="tiles",
                 what=f"model tiers chosen per {tiers['tile']}-pixel tile (relit SNR within {tiers['tolerance_db']:g} dB "
                      f"of the recovered model on held-out skies): {counts}; joined into window_tiers.exr"),
            dict(name="tier_file_bytes", value=tiers["file_bytes"], unit="bytes",
                 what=f"window_tiers.exr ({tiers['memory_bytes']:,} B in memory against "
                      f"{tiers['reference_memory_bytes']:,} B for the coded window)"),
            dict(name="tier_psnr", value=tiers["psnr_db_vs_truth"], unit="dB",
                 what=f"PSNR of the tier model relit under a held-out sky against the truth "
                      f"({_f(tiers['psnr_db_vs_recovered'])} dB against the recovered model)"),
        ]
    out += [
        dict(name="render_seconds_per_frame", value=rn["seconds_per_frame_mean"], unit="s",
             what=f"Cycles CPU, {rn['resolution'][0]}x{rn['resolution'][1]}, {rn['samples']} samples + OIDN, "
                  f"mean of {rn['frames']} frames (max {_f(rn['seconds_per_frame_max'])}); windows via "
                  f"{'the Vitrail Window node' if rn['vitrail_node'] else 'Image Textures filled by ltm.relight'}"),
    ]
    ch = r.get("charts", {})
    if ch.get("tier_charts", "ok") != "ok":
        out.append(dict(name="tier_charts", value=0, unit="charts", what=f"not drawn: {ch['tier_charts']}"))
    node = rn.get("node_vs_demo_psnr_db_min")
    if node is not None and math.isfinite(node):
        out.append(dict(name="node_vs_demo_psnr_min", value=node, unit="dB",
                        what="agreement of the Vitrail Window node's relit image with the demo's own relighting "
                             "(same LTM, same World, independent sky sampling), worst window and frame"))
    return out


def write(out: str, cfg, r: Dict[str, dict], timings: List[dict], records: Dict[str, dict] = None) -> None:
    """``timings``: this run's (skipped stages at 0 s); ``records``: each stage's record, whose
    seconds are those of the run that produced its outputs (so the total is a whole run's)."""
    figs = figures(cfg, r)
    records = records or {}
    load = os.getloadavg()
    meta = {"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "machine": platform.machine(), "cores": os.cpu_count(),
            "load_average": load, "python": platform.python_version()}
    last = [{"stage": t["stage"], "seconds": records.get(t["stage"], {}).get("seconds", t["seconds"]),
             "cpu_seconds": records.get(t["stage"], {}).get("cpu_seconds", t["cpu_seconds"]),
             "finished": records.get(t["stage"], {}).get("finished"), "skipped_now": t.get("skipped", False)}
            for t in timings]
    total = sum(t["seconds"] for t in last)
    doc = {"figures": figs, "stages": r, "timings": last, "total_seconds": total, "machine": meta,
           "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()}}
    tmp = os.path.join(out, "summary.json.tmp")
    with open(tmp, "w") as f:
        json.dump(doc, f, indent=2, default=float)
    os.replace(tmp, os.path.join(out, "summary.json"))

    lines = ["# VITRAIL cathedral demo: measured figures", "",
             f"{meta['date']}, {meta['cores']} cores, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}.", "",
             "| figure | value | what was measured |", "|---|---:|---|"]
    for fg in figs:
        v = fg["value"]
        val = f"{v:,}" if isinstance(v, int) else (f"{v:.3g}" if isinstance(v, float) and abs(v) >= 1e6 else _f(v))
        lines.append(f"| {fg['name']} | {val} {fg['unit']} | {fg['what']} |")
    lines += ["", "## Stage timings", "",
              "Wall and CPU seconds of each stage in the run that produced its outputs (CPU counts every thread).", "",
              "| stage | wall s | CPU s | finished |", "|---|---:|---:|---|"]
    for t in last:
        lines.append(f"| {t['stage']} | {t['seconds']:.1f} | {t['cpu_seconds']:.1f} | {t['finished'] or ''} |")
    lines.append(f"| total | {total:.1f} | {sum(t['cpu_seconds'] for t in last):.1f} | |")
    lines += ["", "## Outputs", "",
              "`frames/` (the animation, PNG), `contact_sheet.png`, `charts/`, `window_tiers.exr` (the window modelled per tile by tier), `window.exr` (the recovered LTM, "
              "coded in the dictionary), `dictionary.exr`, `summary.json` (these figures, every stage's results), "
              "`stages/` (intermediate data and per-stage records; rerunning skips what is up to date)."]
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
