#!/usr/bin/env python3
"""Memory and relight time per level of detail, as the Blender "Vitrail Window" node sees them.

    .venv/bin/python bench/bench_lod_node.py                         # 256x256 camera, 128x128 light, w = 9
    .venv/bin/python bench/bench_lod_node.py --camera 512 --light 256 --repeat 7 --json lod.json

Runs in bpy (Blender 5.0.1 as a Python module; PYTHONPATH=<build>/python for the vitrail module).
One simulated RGB window is saved once per model tier (tiers/tiers.h): transmittance
(``fit_transmittance``), homogeneous (``fit_homogeneous``), banded (the simulated band) and coded
(a K = 64 dictionary learnt on it, 4 terms a row). For each tier the node loads the file and builds its
pyramid once (``vitrail.lod_pyramid``; levels above 0 are banded for both tiers), then, with Level
of Detail = Manual and each level in turn, the figures are:

* coefficients: the level's model bytes (``Ltm.nbytes``: band, or codes and row index);
* image: the node's RGBA float image (W × H × 16 bytes; the relit cache holds one more copy);
* node relight: one forced relight through the node (``handlers.relight_node`` with the relit
  cache emptied): colour conversion, light pooling, the level's relight, alpha, the image write.
  The light plane itself (sky lookups at the full light size, the same for every level) comes
  from its cache; its cost is reported once;
* library relight: ``LodPyramid.relight`` alone (pooling included).

Times are the best of ``--repeat`` runs; the ratio is against level 0 of the same tier in the
same run (the machine is shared and noisy: the ratios are the figures).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "blender"))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402


def _best(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def make_files(directory, camera, light, window, seed=1):
    """{tier: path}: one simulated window saved in each model tier (tiers/tiers.h), cheapest first."""
    import vitrail
    import vitrail.simulate as sim

    g = vitrail.BandGeometry(camera_size=(camera, camera), light_size=(light, light), window=window)
    ltm = sim.glass(g, channels=3, seed=seed, pane_size=camera / 6).ltm
    D = vitrail.learn_dictionary(ltm, atoms=64, shift=0, epochs=1, seed=0, max_training=20000)
    models = {"transmittance": vitrail.fit_transmittance(ltm), "homogeneous": vitrail.fit_homogeneous(ltm),
              "banded": ltm, "coded": vitrail.fit_coded(ltm, D, max_nonzeros=4)}
    files = {}
    for tier, model in models.items():
        files[tier] = os.path.join(directory, f"window_{tier}.exr")
        model.save(files[tier])
    return files


def measure_tier(path, repeat):
    import bpy

    import scenes
    from blender_addon import cache, handlers, node as node_mod

    scene = scenes.empty_scene()
    scenes.env_world(scene, scenes.hdri("forest"))
    obj, _mat, vw = scenes.window(scene)
    cache.clear()
    vw.lod_mode = "MANUAL"
    vw.level_of_detail = 0
    t = time.perf_counter()
    vw.filepath = path                                 # load + pyramid + sky + level 0
    first = time.perf_counter() - t
    assert vw.status_level == "OK", vw.status
    _key, loaded = cache.load_ltm(bpy.path.abspath(path))
    pyramid = loaded.pyramid

    def load_again():
        cache.ltms.clear()
        cache.load_ltm(path)

    load = _best(load_again, max(1, repeat // 2))      # read + pyramid + alphas
    import vitrail

    read = _best(lambda: vitrail.load(path), max(1, repeat // 2))
    depsgraph = bpy.context.evaluated_depsgraph_get()

    light_size, matrix = loaded.ltm.geometry.light_size, np.array(obj.matrix_world)

    def light_miss():
        cache.lights.clear()
        return node_mod.sky_light(vw, scene, depsgraph, light_size, matrix)

    light_s = _best(light_miss, repeat)
    light, _ = light_miss()
    rows = []
    for k in range(len(pyramid)):
        vw.level_of_detail = k
        assert vw.lod_level == k, (vw.lod_level, k)

        def forced():
            cache.relit.clear()
            node_mod._image_keys.clear()
            assert handlers.relight_node(vw, scene)

        node_s = _best(forced, repeat)
        lib_s = _best(lambda: pyramid.relight(light, k), repeat)
        g = pyramid.level(k).geometry
        w, h = g.camera_size
        rows.append({"level": k, "camera": list(g.camera_size), "light": list(g.light_size), "window": g.window,
                     "kind": pyramid.level(k).kind, "coefficient_bytes": int(pyramid.level(k).nbytes),
                     "image_bytes": w * h * 16, "node_relight_s": node_s, "library_relight_s": lib_s})
    return {"path": path, "levels": rows, "pyramid_bytes": int(pyramid.nbytes), "first_relight_s": first,
            "read_s": read, "load_and_pyramid_s": load, "light_plane_s": light_s}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--camera", type=int, default=256)
    ap.add_argument("--light", type=int, default=128)
    ap.add_argument("--window", type=int, default=9)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--smoke", action="store_true", help="a few seconds at a tiny size (CI)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.camera, args.light, args.repeat = 32, 16, 1

    import blender_addon

    blender_addon.register()
    try:
        with tempfile.TemporaryDirectory() as d:
            files = make_files(d, args.camera, args.light, args.window)
            results = {tier: measure_tier(p, args.repeat) for tier, p in files.items()}
    finally:
        blender_addon.unregister()

    mb = lambda b: b / 2**20  # noqa: E731
    print(f"VITRAIL Window node, level of detail: {args.camera}x{args.camera} camera, {args.light}x{args.light} light, "
          f"w = {args.window}, RGB; best of {args.repeat}; ratio = node relight / level 0's (same tier, same run)\n")
    print("| tier | level | camera | light | w | kind | coefficients MB | image MB | node relight ms | ratio "
          "| library relight ms |")
    print("|---|---:|---|---|---:|---|---:|---:|---:|---:|---:|")
    for tier, r in results.items():
        base = r["levels"][0]["node_relight_s"]
        for row in r["levels"]:
            (cw, ch), (lw, lh) = row["camera"], row["light"]
            print(f"| {tier} | {row['level']} | {cw}x{ch} | {lw}x{lh} | {row['window']} | {row['kind']} | "
                  f"{mb(row['coefficient_bytes']):.3f} | {mb(row['image_bytes']):.3f} | "
                  f"{row['node_relight_s'] * 1e3:.2f} | {row['node_relight_s'] / base:.3f} | "
                  f"{row['library_relight_s'] * 1e3:.2f} |")
    print()
    for tier, r in results.items():
        level0 = r["levels"][0]["coefficient_bytes"]
        extra = r["pyramid_bytes"] - level0
        print(f"{tier}: pyramid {mb(r['pyramid_bytes']):.2f} MB (levels >= 1: +{100 * extra / level0:.1f}% of "
              f"level 0); "
              f"read {r['read_s'] * 1e3:.0f} ms, read + pyramid + alphas {r['load_and_pyramid_s'] * 1e3:.0f} ms "
              f"(once per file); light plane (sky lookups, cache miss) {r['light_plane_s'] * 1e3:.1f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "results": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
