#!/usr/bin/env python3
"""A virtual cathedral tour, end to end on built-in data (the paper's Sec. VII-C and its
conclusion: a window digitised in situ, relit by the sky of any time of day):

  1. dictionary  simulate two sample slabs of one glass type; learn its dictionary from the first
                 (Algorithm 1) and measure it on the second (eq. 10 against eq. 7, same patterns)
  2. timelapse   simulate a window of that glass captured under a real-sky time lapse (an HDRI of
                 the bpy wheel, the sun on its path, clouds), with planted night and sun-behind frames
  3. screening   find the frames that would poison the recovery (night, sun behind the window)
  4. recovery    recover the window's LTM tile by tile, in the dictionary, into the OpenEXR container
  5. relight     relight it under the sky behind each window of the nave, for each animation frame
  6. render      a small cathedral interior in Blender (nave, pillars, a rose and four lancets),
                 Cycles, a time-of-day animation with the camera moving down the nave
  7. contact     the frames on one contact sheet
  8. charts      time lapse and screening, recovery and relighting, speed-accuracy of model tiers
  9. summary     summary.md and summary.json: every figure measured, with what was measured

Every stage writes its outputs to the output folder and a record under stages/; rerunning skips
the stages whose outputs exist and whose parameters did not change (--force redoes them).

    .venv/bin/python examples/cathedral_demo.py                 # out/cathedral/, < 15 min on 2 cores
    .venv/bin/python examples/cathedral_demo.py --quick --out /tmp/cq   # tiny sizes, about a minute
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import warnings
from typing import Dict

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vitrail  # noqa: E402
import vitrail.simulate as sim  # noqa: E402
from cathedral import sky  # noqa: E402
from cathedral.pipeline import Pipeline  # noqa: E402

#: Stained-glass pane colours (transmittance per channel): ruby, cobalt, gold, emerald, violet,
#: pale amber, sky blue, clear.
PALETTE = [(0.78, 0.10, 0.09), (0.10, 0.22, 0.80), (0.90, 0.66, 0.12), (0.10, 0.58, 0.22),
           (0.46, 0.16, 0.62), (0.86, 0.74, 0.46), (0.34, 0.60, 0.86), (0.84, 0.84, 0.80)]


@dataclasses.dataclass
class Config:
    # 1. the glass type and its dictionary
    material: str = "heterogeneous"
    sample_camera: int = 64
    sample_light: int = 32
    window: int = 9
    atoms: int = 256
    shift: int = 1
    dict_test_patterns: int = 45
    test_camera: int = 40
    # 2. the window and its time lapse
    camera: int = 96
    light: int = 48
    pane_size: float = 14.0
    frames: int = 120
    days: float = 1.5
    night_frames: tuple = (3, 40, 77, 110)
    sun_behind_frames: tuple = (18, 27, 55, 64, 92)
    acquisition_hdri: str = "courtyard"
    fov: float = 70.0
    noise: float = 0.01
    # 4. recovery
    tile: int = 48
    coupled: bool = False
    # 6. rendering
    render_hdri: str = "sunset"
    anim_frames: int = 24
    resolution: tuple = (320, 180)
    samples: int = 16
    light_gain: float = 4.0
    windows: str = "auto"          # "node" (the add-on's Vitrail Window node), "image", or "auto"
    # 8. charts
    tier_chart_args: str = "--quick --samples 30 --repeat 1"   # bench/bench_speed_accuracy.py at a small size
    tier_tile: int = 16               # camera pixels per tile of the model-tier choice
    tier_tolerance_db: float = 30.0   # relit SNR each tile's model keeps against the recovered one
    seed: int = 1

    @classmethod
    def quick(cls) -> "Config":
        return cls(sample_camera=24, sample_light=12, atoms=48, dict_test_patterns=25, test_camera=24, camera=32, light=16,
                   pane_size=8.0, frames=40, days=1.0, night_frames=(2, 30), sun_behind_frames=(9, 21),
                   tile=16, anim_frames=3, resolution=(96, 54), samples=8,
                   tier_chart_args="--quick --samples 5 --repeat 1")


STAGES = ["dictionary", "timelapse", "screening", "recovery", "relight", "render", "contact", "charts", "summary"]
WINDOW_NORMAL = (0.0, -1.0, 0.0)   # the acquired window faces south (Blender axes: +Y north)


def _progress_bar(desc: str, total: float = 1.0):
    """A tqdm bar driven by the library's fraction callbacks (returns the callback and the bar)."""
    from tqdm import tqdm

    bar = tqdm(total=100, desc=f"      {desc}", unit="%", leave=False, dynamic_ncols=True, mininterval=0.5,
               bar_format="{desc} {bar} {n:.0f}% [{elapsed}<{remaining}]")

    def cb(fraction) -> bool:
        n = int(min(100.0, 100.0 * float(fraction)))
        if n > bar.n:
            bar.update(n - bar.n)   # tqdm throttles the redraws itself
        return True
    return cb, bar


def _save_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, default=float)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------
# 1. dictionary

def stage_dictionary(p: Pipeline, cfg: Config) -> dict:
    g = vitrail.BandGeometry(camera_size=(cfg.sample_camera,) * 2, light_size=(cfg.sample_light,) * 2,
                             window=cfg.window)
    sample = sim.glass(g, channels=3, material=cfg.material, seed=cfg.seed)
    # The held-out slab is smaller: it measures the dictionary, its size only costs time.
    gt = vitrail.BandGeometry(camera_size=(cfg.test_camera,) * 2, light_size=(cfg.test_camera // 2,) * 2,
                              window=cfg.window)
    held_out = sim.glass(gt, channels=3, material=cfg.material, seed=cfg.seed + 1)
    cb, bar = _progress_bar("learning")
    t0 = time.perf_counter()
    D = vitrail.learn_dictionary(sample.ltm, atoms=cfg.atoms, shift=cfg.shift, material=f"simulated {cfg.material}",
                                 epsilon=0.01, seed=cfg.seed, progress=cb)
    learn_s = time.perf_counter() - t0
    bar.close()
    vitrail.save_dictionary_exr(D, p.path("dictionary.exr"))
    # The dictionary's worth: the held-out slab of the same glass under P < nu Gaussian patterns,
    # eq. (10) in the dictionary against eq. (7) on the same data.
    L = sim.patterns("gaussian", cfg.dict_test_patterns, light_size=gt.light_size, channels=1, seed=cfg.seed + 2)
    Y = sim.observe(held_out.ltm, L, noise=cfg.noise, seed=cfg.seed + 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        t0 = time.perf_counter()
        e10 = vitrail.recover_sparse(Y, L, gt, D, mu="auto", shift=cfg.shift)
        e10_s = time.perf_counter() - t0
        e7 = vitrail.recover_banded(Y, L, gt)
    atoms = np.asarray(D.atoms)
    np.save(p.path("stages", "atoms.npy"), atoms)
    return {"atoms": int(atoms.shape[0]), "window": cfg.window, "shift": cfg.shift, "learn_seconds": learn_s,
            "sample_geometry": repr(g), "test_geometry": repr(gt), "training_ltfs": int(cfg.sample_camera ** 2 * 3),
            "test_patterns": cfg.dict_test_patterns, "nu": g.nu,
            "eq10_snr_db": vitrail.snr(held_out.ltm, e10), "eq7_snr_db": vitrail.snr(held_out.ltm, e7),
            "eq10_seconds": e10_s, "eq10_mean_terms": float(e10.metadata.get("mean_terms", float("nan")))}


# ------------------------------------------------------------------------------------------
# 2. time lapse

def _natural_illumination(cfg: Config, light_size):
    """The time lapse behind the window (engineer "natural"'s simulate/sky.h): the public
    vitrail.simulate.natural_illumination, or its binding while the wrapper is not in the tree."""
    kw = dict(normal=list(WINDOW_NORMAL), fov=cfg.fov, days=cfg.days, night_frames=list(cfg.night_frames),
              sun_behind_frames=list(cfg.sun_behind_frames), seed=cfg.seed)
    cb, bar = _progress_bar("time lapse")
    if hasattr(sim, "natural_illumination"):
        L, info = sim.natural_illumination(light_size, cfg.frames, hdri=sky.hdri_path(cfg.acquisition_hdri),
                                           progress=cb, **kw)
        condition = dict(getattr(info, "metadata", {}).get("condition_number", {}))
        frames = info
    else:
        env = vitrail._vitrail.load_environment(sky.hdri_path(cfg.acquisition_hdri))
        L, frames, cond, _ = vitrail._vitrail.natural_illumination(env, tuple(light_size), dict(frames=cfg.frames, **kw),
                                                                   progress=cb)
        condition = {n: c["median"] for n, c in zip("RGB", cond)}
    bar.close()
    frames = [dict(f) if isinstance(f, dict) else dict(vars(f)) for f in frames]
    return np.ascontiguousarray(L, np.float32), frames, condition


def stage_timelapse(p: Pipeline, cfg: Config) -> dict:
    g = vitrail.BandGeometry(camera_size=(cfg.camera,) * 2, light_size=(cfg.light,) * 2, window=cfg.window)
    window = sim.glass(g, channels=3, material=cfg.material, seed=cfg.seed + 10, pane_size=cfg.pane_size,
                       palette=PALETTE)
    window.ltm.save(p.path("stages", "truth.exr"))
    np.save(p.path("stages", "labels.npy"), window.labels)
    L, frames, condition = _natural_illumination(cfg, g.light_size)
    # The camera exposes (brackets) each frame for itself, as the paper's HDR captures did: noise is
    # relative to each frame's own signal. One noise level for the whole lapse would let the few
    # sun-behind frames, thousands of times brighter, set it (measured: 19x the ordinary frames' RMS).
    clean = sim.observe(window.ltm, L, noise=0.0)
    Y = np.concatenate([sim.add_noise(clean[p:p + 1], cfg.noise, seed=cfg.seed + 11 + p) if clean[p].any() else clean[p:p + 1]
                        for p in range(clean.shape[0])])
    np.save(p.path("stages", "L.npy"), L)
    np.save(p.path("stages", "Y.npy"), Y)
    _save_json(p.path("stages", "frames.json"), frames)
    planted = {int(f.get("index", i)): f.get("planted") for i, f in enumerate(frames) if f.get("planted")}
    return {"geometry": repr(g), "frames": int(L.shape[0]), "hdri": cfg.acquisition_hdri, "noise": cfg.noise,
            "planted": {str(k): v for k, v in sorted(planted.items())},
            "night": [int(f.get("index", i)) for i, f in enumerate(frames) if f.get("night")],
            "sun_behind": [int(f.get("index", i)) for i, f in enumerate(frames) if f.get("sun_behind")],
            "window_condition_number_median": condition,
            "mean_radiance": [float(v) for v in L.mean(axis=(1, 2, 3))]}


# ------------------------------------------------------------------------------------------
# 3. screening

def stage_screening(p: Pipeline, cfg: Config, timelapse: dict) -> dict:
    L = np.load(p.path("stages", "L.npy"))
    Y = np.load(p.path("stages", "Y.npy"))
    screen = getattr(vitrail, "screen_frames", None) or vitrail._vitrail.screen_frames
    report = screen(L, Y)
    frames, kept, rejected = _screening_parts(report)
    reasons = {int(f["index"]): f["reason"] for f in frames if not f["keep"]}
    by_index = {int(f["index"]): f for f in frames}
    # "Should go": what was planted, plus frames that the schedule made night or put the sun
    # behind the window by itself.
    truth = {int(k): v for k, v in timelapse["planted"].items()}
    for i in timelapse["night"]:
        truth.setdefault(i, "night")
    for i in timelapse["sun_behind"]:
        truth.setdefault(i, "sun_behind")
    found = sorted(set(rejected) & set(truth))
    missed = sorted(set(truth) - set(rejected))
    extra = sorted(set(rejected) - set(truth))
    _save_json(p.path("stages", "screening.json"), {"frames": frames, "kept": kept, "rejected": rejected})
    return {"kept": len(kept), "rejected": len(rejected), "reasons": {str(k): v for k, v in sorted(reasons.items())},
            "should_go": {str(k): v for k, v in sorted(truth.items())}, "found": found, "missed": missed,
            "extra": extra, "kept_indices": list(map(int, kept)),
            # Frames rejected though nothing was planted there: twilight, dark but not yet night.
            "extra_detail": {str(i): f"{reasons[i]}, brightness {by_index[i].get('brightness', float('nan')):.3g} of the median"
                             for i in extra}}


def _screening_parts(report):
    """(frames [dict], kept, rejected) from vitrail.screen_frames' result, whatever its shape."""
    if isinstance(report, tuple):
        frames, kept, rejected = report[0], report[1], report[2]
    elif isinstance(report, dict):
        frames, kept, rejected = report["frames"], report["kept"], report["rejected"]
    else:
        frames, kept, rejected = report.frames, report.kept, report.rejected
    frames = [dict(f) if isinstance(f, dict) else {k: getattr(f, k) for k in ("index", "keep", "reason", "brightness",
                                                                              "peak_to_mean")} for f in frames]
    return frames, [int(i) for i in kept], [int(i) for i in rejected]


# ------------------------------------------------------------------------------------------
# 4. recovery

def stage_recovery(p: Pipeline, cfg: Config, screening: dict) -> dict:
    g = vitrail.BandGeometry(camera_size=(cfg.camera,) * 2, light_size=(cfg.light,) * 2, window=cfg.window)
    keep = np.asarray(screening["kept_indices"], int)
    L = np.load(p.path("stages", "L.npy"))[keep]
    Y = np.load(p.path("stages", "Y.npy"))[keep]
    D = vitrail.load_dictionary_exr(p.path("dictionary.exr"))
    out = p.path("window.exr")
    cb, bar = _progress_bar("recovering")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vitrail.VitrailWarning)
        if hasattr(vitrail, "recover_tiled"):
            if os.path.exists(out) and p.force:
                os.remove(out)
            vitrail.recover_tiled(Y, L, g, out, method="sparse", dictionary=D, tile=cfg.tile, resume=not p.force,
                                  progress=cb, shift=cfg.shift, coupled=cfg.coupled)
            tiled = True
        else:   # until the tiled recovery lands: one solve of the whole window, then one save
            ltm = vitrail.recover_sparse(Y, L, g, D, mu="auto", shift=cfg.shift, coupled=cfg.coupled, progress=cb)
            ltm.save(out)
            tiled = False
    seconds = time.perf_counter() - t0
    bar.close()
    ltm = vitrail.load(out)
    truth = vitrail.load(p.path("stages", "truth.exr"))
    bytes_ = os.path.getsize(out)
    info = vitrail.inspect(out)
    return {"snr_db": vitrail.snr(truth, ltm), "seconds": seconds, "frames_used": int(len(keep)),
            "tiled": tiled, "tile": cfg.tile, "file_bytes": bytes_, "bytes_per_pixel": bytes_ / cfg.camera ** 2,
            "banded_float32_bytes": cfg.camera ** 2 * 3 * cfg.window ** 2 * 4, "kind": info.get("kind"),
            "pixel_channels_per_second": cfg.camera ** 2 * 3 / seconds,
            "mean_terms": float(ltm.metadata.get("mean_terms", float("nan"))) if hasattr(ltm, "metadata") else None}


# ------------------------------------------------------------------------------------------
# 5. relight: the sky behind each window of the nave, frame by frame

def _nave_windows():
    from cathedral import windows
    return windows.default_windows()


def _anim(cfg: Config):
    """Per animation frame: the World's rotation (radians; the sun sweeps across the sky) and the camera's y."""
    n = cfg.anim_frames
    t = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    return list(np.deg2rad(-100.0 + 200.0 * t)), list(23.0 - 8.0 * t)


def stage_relight(p: Pipeline, cfg: Config) -> dict:
    truth = vitrail.load(p.path("stages", "truth.exr"))
    ltm = vitrail.load(p.path("window.exr"))
    env = sky.load_hdri(cfg.render_hdri)
    rotation, _ = _anim(cfg)
    wins = _nave_windows()
    relit = {w.name: np.zeros((cfg.anim_frames, cfg.camera, cfg.camera, 3), np.float32) for w in wins}
    skies = {w.name: np.zeros((cfg.anim_frames, cfg.light, cfg.light, 3), np.float32) for w in wins}
    psnr = []
    for f, rot in enumerate(rotation):
        for w in wins:
            s = sky.window_sky(env, w.normal, size=(cfg.light, cfg.light), fov_deg=cfg.fov, rotation_z=rot)
            skies[w.name][f] = s
            relit[w.name][f] = ltm.relight(s)
            psnr.append(vitrail.psnr(relit[w.name][f], truth.relight(s)))
    np.savez_compressed(p.path("stages", "relit.npz"), **relit)
    np.savez_compressed(p.path("stages", "skies.npz"), **skies)
    flood = np.ones((cfg.light, cfg.light, 3), np.float32)
    out = {"psnr_db_mean": float(np.mean(psnr)), "psnr_db_min": float(np.min(psnr)),
           "psnr_db_max": float(np.max(psnr)), "relit_images": len(psnr),
           "floodlight_psnr_db": vitrail.psnr(ltm.relight(flood), truth.relight(flood)), "hdri": cfg.render_hdri}
    out["tiers"] = _tier_model(p, cfg, ltm, truth, np.concatenate([skies[w.name] for w in wins]))
    return out


def _tier_model(p: Pipeline, cfg: Config, ltm, truth, skies) -> dict:
    """Model no more than the window needs: per tile the cheapest tier whose relighting of held-out
    skies stays within cfg.tier_tolerance_db of the recovered model, joined into window_tiers.exr."""
    held_out = skies[:: max(1, len(skies) // 8)][:8]  # the nave's skies: never seen by the recovery
    rep = vitrail.choose_tiers(ltm, held_out, min_snr_db=cfg.tier_tolerance_db, tile_size=cfg.tier_tile)
    mixed = vitrail.assemble_tiers(ltm, rep)
    path = p.path("window_tiers.exr")
    mixed.save(path)
    test = skies[len(skies) // 2 + 1]
    return {"counts": rep.counts(), "tile": cfg.tier_tile, "tolerance_db": cfg.tier_tolerance_db,
            "tier_map": mixed.metadata["tier_map"], "file_bytes": os.path.getsize(path),
            "memory_bytes": int(mixed.nbytes), "reference_memory_bytes": int(ltm.nbytes),
            "psnr_db_vs_truth": vitrail.psnr(mixed.relight(test), truth.relight(test)),
            "psnr_db_vs_recovered": vitrail.psnr(mixed.relight(test), ltm.relight(test))}


# ------------------------------------------------------------------------------------------
# 6. render

def stage_render(p: Pipeline, cfg: Config) -> dict:
    from cathedral import render, scene as scn

    rotation, camera_y = _anim(cfg)
    relit = np.load(p.path("stages", "relit.npz"))
    # One exposure for the whole animation: the 90th percentile of the relit panes over all frames
    # maps to 1 (the sun flaring behind a lancet may exceed it, as it would for a real camera).
    level = float(np.percentile(np.concatenate([relit[k].ravel() for k in relit.files]), 90))
    use_node = _vitrail_node_available(cfg.windows)
    spec = scn.SceneSpec(windows=_nave_windows(), hdri_path=sky.hdri_path(cfg.render_hdri), sky_rotation=rotation,
                         camera_y=camera_y, window_pixels=(cfg.camera, cfg.camera), emission=1.0 / max(level, 1e-6),
                         resolution=tuple(cfg.resolution), samples=cfg.samples, use_vitrail_node=use_node,
                         ltm_path=p.path("window.exr"), light_gain=cfg.light_gain, fov=cfg.fov)
    from tqdm import tqdm

    bar = tqdm(total=cfg.anim_frames, desc="      frames", unit="frame", leave=False, dynamic_ncols=True)
    by_frame = lambda f: {k: relit[k][f - 1] for k in relit.files}  # noqa: E731
    records = render.render_animation(spec, p.path("frames"), None if use_node else by_frame,
                                      progress=lambda done, total, s: bar.update(1), reference=by_frame)
    bar.close()
    _save_json(p.path("frames", "frames.json"), {"records": records, "emission": spec.emission,
                                                 "light_gain": spec.light_gain, "vitrail_node": use_node})
    secs = [r["seconds"] for r in records]
    node_psnr = [v for r in records for v in r["node_vs_demo_psnr_db"].values() if v is not None]
    return {"node_vs_demo_psnr_db_min": float(np.min(node_psnr)) if node_psnr else None,"frames": len(records), "resolution": list(cfg.resolution), "samples": cfg.samples,
            "seconds_per_frame_mean": float(np.mean(secs)), "seconds_per_frame_max": float(np.max(secs)),
            "vitrail_node": use_node, "emission": spec.emission}


def _vitrail_node_available(mode: str) -> bool:
    """Whether to drive the windows with the add-on's Vitrail Window node ("auto": if it registers)."""
    if mode == "image":
        return False
    try:
        from cathedral import scene as scn

        scn.register_addon()
        ok = scn.addon_registered()
    except Exception as e:  # noqa: BLE001  (any failure of a half-installed add-on means: not available)
        if mode == "node":
            raise RuntimeError(f"--windows node: the Vitrail Window add-on could not be registered: {e}") from e
        print(f"      (Vitrail Window node unavailable: {e}; using Image Textures relit by the demo)", file=sys.stderr)
        return False
    if mode == "node" and not ok:
        raise RuntimeError("--windows node: blender_addon registered no ShaderNodeVitrailWindow")
    return ok


# ------------------------------------------------------------------------------------------
# 7-9

def stage_contact(p: Pipeline, cfg: Config) -> dict:
    from cathedral import contact

    with open(p.path("frames", "frames.json")) as f:
        recs = json.load(f)["records"]
    paths = [p.path(r["path"]) for r in recs]
    labels = [f"frame {r['frame']}  sky {np.rad2deg(r['sky_rotation']):+.0f}°" for r in recs]
    shape = contact.contact_sheet(paths, p.path("contact_sheet.png"), labels=labels)
    return {"frames": len(paths), "size": list(shape)}


def stage_charts(p: Pipeline, cfg: Config, results: Dict[str, dict]) -> dict:
    from cathedral import charts

    os.makedirs(p.path("charts"), exist_ok=True)
    written = charts.demo_charts(p, cfg, results)
    tiers, why_not = charts.tier_charts(p.path("charts"), cfg.tier_chart_args)
    if why_not:
        print(f"      tier charts: {why_not}", file=sys.stderr)
    return {"charts": [os.path.relpath(w, p.out) for w in written + tiers], "tier_charts": why_not or "ok",
            "retry": bool(why_not) and cfg.tier_chart_args.strip() != "none"}


def stage_summary(p: Pipeline, cfg: Config, results: Dict[str, dict]) -> dict:
    from cathedral import summary

    summary.write(p.out, cfg, results, p.timings, p.records)
    return {"written": ["summary.md", "summary.json"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/cathedral", help="output folder (created)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a test run of every stage, about a minute)")
    ap.add_argument("--force", action="store_true", help="redo every stage even if its outputs are up to date")
    ap.add_argument("--frames", type=int, help="animation frames (default 24; quick 3)")
    ap.add_argument("--samples", type=int, help="Cycles samples per pixel (default 16)")
    ap.add_argument("--resolution", help="render size WxH (default 320x180)")
    ap.add_argument("--tier-charts", metavar="ARGS",
                    help="options of bench/bench_speed_accuracy.py for the tier charts, or 'none' to skip them")
    ap.add_argument("--windows", choices=["auto", "node", "image"], default="auto",
                    help="window shading: the add-on's Vitrail Window node, Image Textures relit by the demo, "
                         "or the node when the add-on registers (default)")
    args = ap.parse_args(argv)
    cfg = Config.quick() if args.quick else Config()
    if args.frames:
        cfg.anim_frames = args.frames
    if args.samples:
        cfg.samples = args.samples
    cfg.windows = args.windows
    if args.tier_charts is not None:
        cfg.tier_chart_args = args.tier_charts
    if args.resolution:
        try:
            cfg.resolution = tuple(int(v) for v in args.resolution.lower().split("x"))
            assert len(cfg.resolution) == 2 and min(cfg.resolution) > 0
        except (ValueError, AssertionError):
            ap.error(f"--resolution: expected WxH such as 320x180, got {args.resolution!r}")
    p = Pipeline(args.out, force=args.force)
    c = dataclasses.asdict(cfg)
    n = len(STAGES)
    t_start = time.perf_counter()
    print(f"VITRAIL cathedral demo -> {p.out}  ({'quick' if args.quick else 'full'} sizes, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})", flush=True)
    r: Dict[str, dict] = {}
    pick = lambda *keys: {k: c[k] for k in keys}  # noqa: E731
    r["dictionary"] = p.run(1, n, "dictionary", "learning the glass type's dictionary", lambda: stage_dictionary(p, cfg),
                            params=pick("material", "sample_camera", "sample_light", "window", "atoms", "shift",
                                        "dict_test_patterns", "test_camera", "noise", "seed"), outputs=["dictionary.exr"])
    r["timelapse"] = p.run(2, n, "timelapse", "simulating the window under a real-sky time lapse",
                           lambda: stage_timelapse(p, cfg),
                           params=pick("material", "camera", "light", "window", "pane_size", "frames", "days",
                                       "night_frames", "sun_behind_frames", "acquisition_hdri", "fov", "noise", "seed"),
                           outputs=["stages/L.npy", "stages/Y.npy", "stages/truth.exr"])
    r["screening"] = p.run(3, n, "screening", "screening the frames", lambda: stage_screening(p, cfg, r["timelapse"]),
                           params={}, outputs=["stages/screening.json"], deps=["timelapse"])
    r["recovery"] = p.run(4, n, "recovery", "recovering the window's LTM tile by tile", lambda: stage_recovery(p, cfg, r["screening"]),
                          params=pick("tile", "coupled", "shift"), outputs=["window.exr"], deps=["dictionary", "screening"])
    r["relight"] = p.run(5, n, "relight", "relighting it under the sky behind each window",
                         lambda: stage_relight(p, cfg), params=pick("render_hdri", "anim_frames", "fov", "tier_tile", "tier_tolerance_db"),
                         outputs=["stages/relit.npz", "window_tiers.exr"], deps=["recovery"])
    r["render"] = p.run(6, n, "render", "rendering the nave with Cycles", lambda: stage_render(p, cfg),
                        params=pick("render_hdri", "anim_frames", "resolution", "samples", "light_gain", "windows"),
                        outputs=["frames/frames.json"] + [f"frames/frame_{f:04d}.png" for f in range(1, cfg.anim_frames + 1)],
                        deps=["relight"])
    r["contact"] = p.run(7, n, "contact", "contact sheet", lambda: stage_contact(p, cfg), params={},
                         outputs=["contact_sheet.png"], deps=["render"])
    r["charts"] = p.run(8, n, "charts", "charts", lambda: stage_charts(p, cfg, r), params=pick("tier_chart_args"),
                        outputs=["charts"], deps=["dictionary", "screening", "recovery", "relight"])
    r["summary"] = p.run(9, n, "summary", "summary", lambda: stage_summary(p, cfg, r), params={},
                         outputs=["summary.md", "summary.json"], deps=["dictionary", "screening", "recovery",
                                                                       "relight", "render", "charts"], always=True)
    print()
    print(p.timing_table())
    print(f"\nwrote {p.out}/ in {time.perf_counter() - t_start:.0f} s: frames/, contact_sheet.png, charts/, "
          f"summary.md, window.exr, dictionary.exr")
    return 0


if __name__ == "__main__":
    sys.exit(main())
