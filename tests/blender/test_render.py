"""Cycles renders of a small scene: the window shows its relit colours, lights the floor, and an
animated sky changes it frame by frame, reproducibly."""
from __future__ import annotations

import math
import os

import bpy
import numpy as np

import scenes
from blender_addon import node as node_mod

RES = 64      # the window fills the central 32x32 pixels: one pixel per LTM camera pixel
SAMPLES = 16


def _front_camera(scene):
    """Orthographic, 4 units wide, looking at the window (2 units, centred at z=1) from -Y."""
    return scenes.camera(scene, location=(0.0, -5.0, 1.0), rotation=(math.pi / 2, 0.0, 0.0), lens_type="ORTHO",
                         ortho_scale=4.0, size=(RES, RES))


def _box_filtered(image):
    """What a box pixel filter sees of a linearly interpolated texture at one texel per pixel:
    the texels weighted 1/8, 3/4, 1/8 along each axis (edges clamped, as with EXTEND)."""
    p = np.pad(image, ((1, 1), (1, 1), (0, 0)), mode="edge")
    rows = 0.125 * p[:-2] + 0.75 * p[1:-1] + 0.125 * p[2:]
    return 0.125 * rows[:, :-2] + 0.75 * rows[:, 1:-1] + 0.125 * rows[:, 2:]


def _window_region(frame):
    return frame[16:48, 16:48, :3]


def _check_window(render, node, tol=0.04):
    expected = _box_filtered(node_mod.read_image(node)[..., :3])
    got = _window_region(render)
    err = np.abs(got - expected).mean() / np.abs(expected).mean()
    assert err < tol, err
    return err


def test_window_shows_relit_colours_and_colours_the_floor(scene, ltm_file):
    path, _ltm = ltm_file
    world = bpy.data.worlds.new("Dark")
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world
    obj, mat, vw = scenes.window(scene)
    vw.sky_source = "IMAGE"
    vw.sky_image = bpy.data.images.load(scenes.hdri("sunrise"))
    vw.sky_strength = 4.0
    vw.filepath = path
    assert vw.status_level == "OK", vw.status
    _front_camera(scene)
    front = scenes.render(scene, SAMPLES)
    _check_window(front, vw)
    assert np.abs(front[:12, :, :3]).max() == 0.0      # around the window: the black world

    # The floor in front of the window, seen from above: lit only by the window's emission.
    bpy.ops.mesh.primitive_plane_add(size=4.0, location=(0.0, -2.0, 0.0))
    floor = bpy.context.object
    floor.data.materials.append(bpy.data.materials.new("Floor"))
    scenes.camera(scene, location=(0.0, -2.0, 6.0), rotation=(0.0, 0.0, 0.0), lens_type="ORTHO",
                  ortho_scale=4.0, size=(32, 32))
    lit = scenes.render(scene, 32)[..., :3]
    emit = mat.node_tree.nodes["Emission"]
    emit.inputs["Strength"].default_value = 0.0
    dark = scenes.render(scene, 4)[..., :3]
    assert dark.max() == 0.0
    floor_light = lit[16:, :].reshape(-1, 3).mean(axis=0)  # the half of the floor nearer the window
    assert np.all(floor_light > 1e-3), floor_light
    # Its colour is the window's: chromaticities agree to a few hundredths.
    window_mean = node_mod.read_image(vw)[..., :3].reshape(-1, 3).mean(axis=0)
    chroma = lambda c: c / c.sum()  # noqa: E731
    np.testing.assert_allclose(chroma(floor_light), chroma(window_mean), atol=0.05)


def test_rotating_hdri_changes_the_window_frame_by_frame(scene, ltm_file, tmp_path):
    path, _ltm = ltm_file
    world, mapping = scenes.env_world(scene, scenes.hdri("city"))
    rot = mapping.inputs["Rotation"]
    for frame, angle in ((1, 0.0), (3, 2.0)):
        rot.default_value = (0.0, 0.0, angle)
        rot.keyframe_insert("default_value", frame=frame)
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    _front_camera(scene)
    scene.frame_start, scene.frame_end = 1, 3
    scene.cycles.samples = SAMPLES
    scene.render.filepath = str(tmp_path / "frame_####")
    assert "FINISHED" in bpy.ops.render.render(animation=True)
    frames = [scenes.read_exr(str(tmp_path / f"frame_{f:04d}.exr")) for f in (1, 2, 3)]
    images = []
    for f, frame in zip((1, 2, 3), frames):
        scene.frame_set(f)
        assert vw.status_level == "OK", vw.status
        images.append(node_mod.read_image(vw)[..., :3])
        _check_window(frame, vw)                      # the render shows that frame's relit window
    for a, b in ((0, 1), (1, 2), (0, 2)):
        diff = np.abs(images[a] - images[b]).mean() / np.abs(images[a]).mean()
        assert diff > 0.05, (a, b, diff)
        rdiff = np.abs(_window_region(frames[a]) - _window_region(frames[b])).mean()
        assert rdiff > 0.5 * np.abs(images[a] - images[b]).mean()
    # Frame 2 rendered again, alone, gives the same pixels.
    scene.frame_set(2)
    again = scenes.render(scene, SAMPLES)
    np.testing.assert_allclose(again, frames[1], rtol=0, atol=1e-6)


def test_moving_sun_changes_the_window_and_renders_per_frame(scene, ltm_file, tmp_path):
    path, _ltm = ltm_file
    world, sky = scenes.sky_world(scene)
    sky.sun_elevation = math.radians(10)
    for frame, angle in ((1, math.radians(80)), (2, math.radians(100))):
        sky.sun_rotation = angle
        sky.keyframe_insert("sun_rotation", frame=frame)
    obj, _mat, vw = scenes.window(scene)
    vw.sky_samples = 1
    vw.render_samples = 4
    vw.filepath = path
    assert "panorama" in vw.status
    _front_camera(scene)
    scene.render.resolution_x = scene.render.resolution_y = RES
    scene.frame_start, scene.frame_end = 1, 2
    scene.cycles.samples = 4
    scene.render.filepath = str(tmp_path / "sun_####")
    assert "FINISHED" in bpy.ops.render.render(animation=True)
    frames = [scenes.read_exr(str(tmp_path / f"sun_{f:04d}.exr")) for f in (1, 2)]
    images = []
    for f, frame in zip((1, 2), frames):
        scene.frame_set(f)
        images.append(node_mod.read_image(vw)[..., :3].copy())
        _check_window(frame, vw, tol=0.08)
    assert np.abs(images[0] - images[1]).mean() > 0.05 * np.abs(images[0]).mean()
    scene.frame_set(1)
    np.testing.assert_array_equal(node_mod.read_image(vw)[..., :3], images[0])   # revisited: same image
    assert not [s for s in bpy.data.scenes if s.name != scene.name]
    assert os.path.isfile(str(tmp_path / "sun_0002.exr"))
