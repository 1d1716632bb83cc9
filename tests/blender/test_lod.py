"""Level of detail from the window's footprint on screen: a far window is relit at a coarser
pyramid level than a near one, renders within a stated PSNR of its full-resolution render, the
manual override wins, and a camera moving over frames changes the level (and re-relights only
when the level changes)."""
from __future__ import annotations

import math

import bpy
import numpy as np
import pytest

import scenes
from blender_addon import cache, node as node_mod

RES = 128                      # render width and height in pixels
FOV = 2 * math.atan(0.5)       # tan(fov / 2) = 1/2: the frame is d units wide at distance d
SIZE = 2.0                     # the window's side in units
CAMERA = 64                    # the LTM's camera side in pixels (levels 64, 32, 16)
# Stated bound: the far window's Cycles render at its automatic level against its render at level 0
# (the window's pixels, peak = the level-0 render's maximum), at 0.222 screen pixels per LTM pixel
# (level 2: 4 LTM pixels per texel). Measured 28.9 dB (bpy 5.0.1, Cycles CPU, 16 samples; 28.7 dB at
# 256: not sampling noise, the coarse level's bilinear lookup blurs a little more than the pixel's box).
FAR_PSNR_DB = 26.0


@pytest.fixture(scope="module")
def big_ltm(tmp_path_factory):
    """A 64x64-camera, 32x32-light, window 5 RGB glass: a three-level pyramid (64, 32, 16)."""
    path = str(tmp_path_factory.mktemp("lod") / "window.exr")
    return path, scenes.make_ltm(path, camera=(CAMERA, CAMERA), light=(32, 32), window=5, seed=3)


def expected_footprint(distance):
    """Screen pixels per LTM pixel of a window facing a perspective camera at ``distance``."""
    return SIZE / (2 * distance * math.tan(FOV / 2)) * RES / CAMERA


def _dark_world(scene):
    world = bpy.data.worlds.new("Dark")
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world


def _setup(scene, path):
    """A window at (0, 0, 1) facing -Y, lit by an HDRI chosen on the node, in front of a black world."""
    _dark_world(scene)
    obj, _mat, vw = scenes.window(scene, size=SIZE)
    vw.sky_source = "IMAGE"
    vw.sky_image = bpy.data.images.load(scenes.hdri("sunrise"))
    vw.sky_strength = 4.0
    vw.filepath = path
    assert vw.status_level == "OK", vw.status
    return obj, vw


def _camera_at(scene, distance):
    return scenes.camera(scene, location=(0.0, -distance, 1.0), rotation=(math.pi / 2, 0.0, 0.0), fov=FOV,
                         size=(RES, RES))


def test_far_window_is_coarser_and_renders_within_the_stated_psnr(scene, big_ltm):
    path, ltm = big_ltm
    obj, vw = _setup(scene, path)
    cam = _camera_at(scene, 3.0)
    bpy.ops.vitrail.relight()
    assert vw.lod_level == 0
    assert vw.lod_footprint == pytest.approx(expected_footprint(3.0), rel=1e-5)   # 1.33 px/px
    assert node_mod.read_image(vw).shape == (64, 64, 4)

    cam.location.y = -18.0                                                        # 0.222 px/px
    bpy.ops.vitrail.relight()
    assert vw.lod_footprint == pytest.approx(expected_footprint(18.0), rel=1e-5)
    assert vw.lod_level == 2 and "level 2 of 3 (16x16), automatic" in vw.status
    far_image = node_mod.read_image(vw)
    assert far_image.shape == (16, 16, 4)
    # The image is the library's level 2 relit from the pooled light plane.
    import vitrail

    light, _ = node_mod.sky_light(vw, scene, bpy.context.evaluated_depsgraph_get(), ltm.geometry.light_size,
                                  np.array(obj.matrix_world))
    expected = ltm.level(2).relight(vitrail.pool_light(light, 2))
    # The node's default half-precision weights: relative error <= 2^-11 of T l.
    np.testing.assert_allclose(far_image[..., :3], expected, rtol=2.0 ** -11, atol=1e-7)

    auto = scenes.render(scene, 16)[..., :3]
    vw.lod_mode = "MANUAL"                                                        # level 0 from far away
    vw.level_of_detail = 0
    assert vw.lod_level == 0 and node_mod.read_image(vw).shape == (64, 64, 4)
    full = scenes.render(scene, 16)[..., :3]
    half = math.ceil(expected_footprint(18.0) * CAMERA / 2) + 1      # the window's pixels, + 1
    region = np.s_[RES // 2 - half:RES // 2 + half, RES // 2 - half:RES // 2 + half]
    assert full[region].max() > 0.1 and full[:RES // 2 - half].max() == 0.0      # the window, on black
    psnr = vitrail.psnr(np.ascontiguousarray(auto[region]), np.ascontiguousarray(full[region]))
    print(f"far window: level 2 vs level 0 render PSNR {psnr:.2f} dB")
    assert psnr > FAR_PSNR_DB, psnr
    # Level 2 seen from close up misses the bound: the automatic level is what meets it.
    cam.location.y = -3.0
    full_near = scenes.render(scene, 16)[..., :3]
    vw.level_of_detail = 2
    coarse_near = scenes.render(scene, 16)[..., :3]
    half = math.ceil(expected_footprint(3.0) * CAMERA / 2)                         # 43 px: inside the frame
    region = np.s_[RES // 2 - half:RES // 2 + half, RES // 2 - half:RES // 2 + half]
    near_psnr = vitrail.psnr(np.ascontiguousarray(coarse_near[region]), np.ascontiguousarray(full_near[region]))
    print(f"near window: level 2 vs level 0 render PSNR {near_psnr:.2f} dB")
    assert near_psnr < FAR_PSNR_DB, near_psnr                                     # measured 22.3 dB


def test_manual_override_wins_and_bias_shifts_the_level(scene, big_ltm):
    path, _ltm = big_ltm
    _obj, vw = _setup(scene, path)
    _camera_at(scene, 18.0)
    bpy.ops.vitrail.relight()
    assert vw.lod_level == 2
    vw.lod_mode = "MANUAL"
    vw.level_of_detail = 1
    assert vw.lod_level == 1 and node_mod.read_image(vw).shape == (32, 32, 4)
    assert vw.lod_footprint == pytest.approx(expected_footprint(18.0), rel=1e-5)   # still measured and shown
    assert "manual; footprint 0.222 px/px" in vw.status
    bpy.ops.vitrail.relight(force=True)                   # and a relight keeps it
    assert vw.lod_level == 1
    vw.lod_mode = "AUTO"
    assert vw.lod_level == 2
    vw.lod_bias = -1.0                                     # one level more detail
    assert vw.lod_level == 1


def test_oblique_window_takes_the_smaller_axis_and_unmeasurable_means_level_0(scene, big_ltm):
    """Orthographic camera, 4 units over 128 pixels: the window (2 units, 64 LTM pixels) covers
    one screen pixel per LTM pixel facing it; turned 60° about the vertical, its width shrinks to
    cos 60° = 1/2 of that: footprint 0.5, level 1 (its height still says 1)."""
    path, _ltm = big_ltm
    obj, vw = _setup(scene, path)
    bpy.ops.vitrail.relight()
    assert vw.lod_level == 0 and vw.lod_footprint == -1.0 and "no scene camera" in vw.status
    scenes.camera(scene, location=(0.0, -5.0, 1.0), rotation=(math.pi / 2, 0.0, 0.0), lens_type="ORTHO",
                  ortho_scale=4.0, size=(RES, RES))
    bpy.ops.vitrail.relight()
    assert vw.lod_footprint == pytest.approx(1.0, rel=1e-5) and vw.lod_level == 0
    obj.rotation_euler = (math.pi / 2, 0.0, math.radians(60.0))
    bpy.ops.vitrail.relight()
    assert vw.lod_footprint == pytest.approx(0.5, rel=1e-5) and vw.lod_level == 1
    scene.render.resolution_percentage = 50                # the render resolution counts
    bpy.ops.vitrail.relight()
    assert vw.lod_footprint == pytest.approx(0.25, rel=1e-5) and vw.lod_level == 2
    _camera_at(scene, -5.0)                                 # perspective, the window behind it: level 0
    bpy.ops.vitrail.relight()
    assert vw.lod_level == 0 and vw.lod_footprint == -1.0 and "behind camera" in vw.status, vw.status


def test_camera_animated_over_frames_updates_the_level(scene, big_ltm):
    path, _ltm = big_ltm
    _obj, vw = _setup(scene, path)
    cam = _camera_at(scene, 3.0)
    for frame, distance in ((1, 3.0), (2, 18.0), (3, 20.0)):
        cam.location.y = -distance
        cam.keyframe_insert("location", frame=frame)
    scene.frame_set(1)
    assert vw.lod_level == 0
    misses, loads = cache.relit.misses, cache.ltms.misses
    scene.frame_set(2)                                     # frame_change_post: the camera is far now
    assert vw.lod_level == 2 and node_mod.read_image(vw).shape == (16, 16, 4)
    assert vw.lod_footprint == pytest.approx(expected_footprint(18.0), rel=1e-5)
    assert cache.relit.misses == misses + 1
    scene.frame_set(3)                                     # farther, same level: no relight
    assert vw.lod_footprint == pytest.approx(expected_footprint(20.0), rel=1e-5) and vw.lod_level == 2
    assert cache.relit.misses == misses + 1
    scene.frame_set(1)                                     # back: level 0 from the cache
    assert vw.lod_level == 0 and node_mod.read_image(vw).shape == (64, 64, 4)
    assert cache.relit.misses == misses + 1
    assert cache.ltms.misses == loads                      # the pyramid was built once, not per frame


def test_viewport_edits_of_camera_lens_and_resolution_update_the_level(scene, big_ltm):
    """depsgraph_update_post: moving the camera, changing its lens or the render resolution."""
    path, _ltm = big_ltm
    _obj, vw = _setup(scene, path)
    cam = _camera_at(scene, 3.0)
    bpy.ops.vitrail.relight()
    assert vw.lod_level == 0
    cam.location.y = -9.0                                  # 0.444 px/px
    bpy.context.view_layer.update()
    assert vw.lod_footprint == pytest.approx(expected_footprint(9.0), rel=1e-5) and vw.lod_level == 1
    cam.data.angle = 2 * math.atan(0.25)                   # twice the magnification: 0.889 px/px
    bpy.context.view_layer.update()
    assert vw.lod_footprint == pytest.approx(2 * expected_footprint(9.0), rel=1e-5) and vw.lod_level == 0
    scene.render.resolution_x = scene.render.resolution_y = RES // 4   # 0.222 px/px
    bpy.context.view_layer.update()
    assert vw.lod_footprint == pytest.approx(expected_footprint(9.0) / 2, rel=1e-5) and vw.lod_level == 2
