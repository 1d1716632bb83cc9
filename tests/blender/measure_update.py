"""Per-frame update costs of a Vitrail Window (prints them; not a test).

    PYTHONPATH=build/python .venv/bin/python tests/blender/measure_update.py

Times, on one scene: an unchanged frame (cache hit), an HDRI world rotated by a keyframe
(direct sampling + relight), and a Sky Texture world with a moving sun (Cycles panorama + relight),
beside a Cycles render of the 64x64 test frame at 16 samples as the peer.
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy  # noqa: E402

import scenes  # noqa: E402
import blender_addon  # noqa: E402


def _best(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    blender_addon.register()
    path = os.path.join(tempfile.mkdtemp(), "window.exr")
    scenes.make_ltm(path, camera=(128, 128), light=(64, 64), window=9)
    scene = scenes.empty_scene()
    world, mapping = scenes.env_world(scene, scenes.hdri("forest"))
    _obj, _mat, vw = scenes.window(scene)
    vw.lod_mode = "MANUAL"  # level 0 (this view would pick level 2): bench/bench_lod_node.py times the others
    vw.filepath = path
    scenes.camera(scene, location=(0, -5, 1), rotation=(math.pi / 2, 0, 0), lens_type="ORTHO", ortho_scale=4,
                  size=(64, 64))
    render = _best(lambda: scenes.render(scene, 16))
    hit = _best(lambda: bpy.ops.vitrail.relight())
    angle = [0.0]

    def rotate():
        angle[0] += 0.1
        mapping.inputs["Rotation"].default_value = (0, 0, angle[0])
        bpy.ops.vitrail.relight()

    hdri = _best(rotate)
    _w, sky = scenes.sky_world(scene)
    vw.render_samples = 16

    def sun():
        sky.sun_rotation += 0.1
        bpy.ops.vitrail.relight()

    pano = _best(sun, repeat=2)
    print(f"LTM 128x128 camera, 64x64 light, window 9; status: {vw.status.splitlines()[0]}")
    print(f"Cycles render 64x64 @16 spp (peer): {render * 1e3:8.1f} ms   ratio 1.00")
    print(f"unchanged frame (cache hit):        {hit * 1e3:8.1f} ms   ratio {hit / render:.3f}")
    print(f"rotated HDRI (sample + relight):    {hdri * 1e3:8.1f} ms   ratio {hdri / render:.3f}")
    print(f"moving sun (panorama + relight):    {pano * 1e3:8.1f} ms   ratio {pano / render:.3f}")
    blender_addon.unregister()


if __name__ == "__main__":
    main()
