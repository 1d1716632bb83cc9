"""The sky behind the window: the light plane ℓ against Cycles' own view of the world.

The oracle: a Cycles camera placed and turned like the window (looking along its local -Z, +Y up),
with the node's field of view and one pixel per light pixel (box filter), renders exactly what the
light plane model says ℓ is. The add-on computes ℓ without rendering for an Environment Texture
(Mapping rotation included) and from a small Cycles panorama for a procedural Sky Texture.
"""
from __future__ import annotations

import math

import bpy
import numpy as np
import pytest

import scenes
from blender_addon import node as node_mod, sky

LIGHT = (16, 12)


def _compare(mine, ref):
    """Relative mean error, correlation and per-channel mean ratios of two light planes."""
    rel = np.abs(mine - ref).mean() / np.abs(ref).mean()
    corr = np.corrcoef(mine.ravel(), ref.ravel())[0, 1]
    ratio = mine.mean(axis=(0, 1)) / ref.mean(axis=(0, 1))
    return rel, corr, ratio


def _directions(matrix, light, fov):
    """World directions (H_l, W_l, 3) of the light pixels' centres, from the library's model."""
    import vitrail

    normal, up = sky.window_view(matrix)
    return np.array([[vitrail._vitrail.light_plane_direction(light, i + 0.5, j + 0.5, normal, up, math.degrees(fov))
                      for i in range(light[0])] for j in range(light[1])])


def test_light_plane_directions_follow_the_window_frame():
    # A window stood up facing -Y (plane rotated 90° about X): the sky behind it is +Y.
    m = np.eye(4)
    m[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    d = _directions(m, (4, 2), math.radians(90))
    assert d.shape == (2, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=1e-12)
    assert np.all(d[..., 1] > 0)                      # all behind the window (+Y)
    assert np.all(d[:, 0, 0] < 0) and np.all(d[:, -1, 0] > 0)   # column 0 on the left (-X)
    assert np.all(d[0, :, 2] > 0) and np.all(d[-1, :, 2] < 0)   # row 0 at the top (+Z)
    # The outer pixel centres sit at 3/4 of tan(45°) on X: the field of view spans the plane.
    np.testing.assert_allclose(d[0, -1, 0] / d[0, -1, 1], 0.75, rtol=1e-12)
    # Scale and translation of the object do not matter; a degenerate matrix is refused.
    m2 = m.copy()
    m2[:3, :3] *= 3.0
    m2[:3, 3] = (5, 6, 7)
    np.testing.assert_allclose(_directions(m2, (4, 2), math.radians(90)), d, atol=1e-12)
    with pytest.raises(sky.SkyError, match="degenerate"):
        sky.window_view(np.zeros((4, 4)))


def test_equirect_lookup_is_cycles_convention():
    # The centre of an equirectangular image faces +X, u = 0.25 faces +Y, the top row is +Z: a map
    # whose colour encodes its column reads back at those columns through the library's sampler.
    import vitrail.simulate

    h, w = 64, 128
    env = np.zeros((h, w, 3), np.float32)
    env[..., 0] = (np.arange(w) + 0.5)[None, :] / w     # u
    env[..., 1] = 1.0 - (np.arange(h) + 0.5)[:, None] / h  # v, from the bottom
    def look(direction, up):
        return vitrail.simulate.sample_light_plane(env, (1, 1), normal=direction, up=up, fov=1.0, samples=1)[0, 0]
    np.testing.assert_allclose(look((1, 0, 0), (0, 0, 1))[:2], [0.5, 0.5], atol=0.01)
    np.testing.assert_allclose(look((0, 1, 0), (0, 0, 1))[:2], [0.25, 0.5], atol=0.01)
    assert look((0, 0, 1), (0, 1, 0))[1] > 0.98


@pytest.mark.parametrize("rotation_z, window_rotation, projection", [
    (0.0, (math.pi / 2, 0.0, 0.0), "EQUIRECTANGULAR"),
    (0.9, (1.2, 0.3, 2.0), "EQUIRECTANGULAR"),
    (0.4, (math.pi / 2, 0.0, 0.5), "MIRROR_BALL"),
])
def test_environment_texture_light_plane_matches_cycles(scene, ltm_file, rotation_z, window_rotation, projection):
    world, _ = scenes.env_world(scene, scenes.hdri("forest"), rotation_z=rotation_z, strength=1.5,
                                projection=projection)
    obj, _mat, vw = scenes.window(scene, rotation=window_rotation)
    vw.sky_samples = 4
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mine, what = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
    assert "HDRI" in what and mine.shape == (LIGHT[1], LIGHT[0], 3) and mine.dtype == np.float32
    ref = scenes.light_plane_by_cycles(scene, obj, LIGHT, vw.field_of_view, samples=64)
    rel, corr, ratio = _compare(mine, ref)
    # Measured: 2.5-4 % mean error (Cycles' sample noise and the HDRI's detail inside a pixel), r > 0.998.
    assert rel < 0.08 and corr > 0.99, (rel, corr)
    np.testing.assert_allclose(ratio, 1.0, atol=0.03)
    # A mirrored or turned lookup would not correlate: the comparison has teeth.
    assert np.corrcoef(mine[:, ::-1].ravel(), ref.ravel())[0, 1] < corr - 0.05


def test_sky_texture_light_plane_matches_cycles(scene, ltm_file):
    world, sky_node = scenes.sky_world(scene)
    sky_node.sun_elevation = math.radians(25)
    sky_node.sun_rotation = math.radians(60)
    obj, _mat, vw = scenes.window(scene)
    vw.sky_samples = 2
    vw.render_samples = 8
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mine, what = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
    assert "panorama" in what
    assert not [s for s in bpy.data.scenes if s.name.startswith(sky.PANO_SCENE)]  # temporary scene gone
    ref = scenes.light_plane_by_cycles(scene, obj, LIGHT, vw.field_of_view, samples=16)
    rel, corr, ratio = _compare(mine, ref)
    assert rel < 0.05 and corr > 0.99, (rel, corr)
    np.testing.assert_allclose(ratio, 1.0, atol=0.03)


def test_chosen_image_with_rotation_equals_world_mapping(scene, ltm_file):
    """Sky 'Image' with a rotation reads the sky as a World whose Mapping node has that rotation."""
    world, _ = scenes.env_world(scene, scenes.hdri("sunset"), rotation_z=0.6)
    obj, _mat, vw = scenes.window(scene)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    via_world, _ = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
    vw.sky_source = "IMAGE"
    vw.sky_image = world.node_tree.nodes["Environment Texture"].image
    vw.sky_rotation = 0.6
    via_image, what = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
    assert "image 'sunset.exr'" in what
    np.testing.assert_allclose(via_image, via_world, rtol=1e-5, atol=1e-6)
    vw.sky_rotation = 0.0
    unrotated, _ = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
    assert np.abs(unrotated - via_world).mean() > 0.05 * np.abs(via_world).mean()


def test_image_sequence_reads_the_frame_file(scene, tmp_path):
    """An image sequence as sky: frame f reads the file numbered f + offset."""
    obj, _mat, vw = scenes.window(scene)
    paths = []
    for i, value in enumerate((0.25, 2.0)):
        img = bpy.data.images.new(f"seq{i}", 8, 4, float_buffer=True)
        img.pixels.foreach_set(np.full(8 * 4 * 4, value, np.float32))
        img.filepath_raw = str(tmp_path / f"sky_{i + 1:04d}.exr")
        img.file_format = "OPEN_EXR"
        img.save()
        paths.append(img.filepath_raw)
        bpy.data.images.remove(img)
    seq = bpy.data.images.load(paths[0])
    seq.source = "SEQUENCE"
    vw.sky_source = "IMAGE"
    vw.sky_image = seq
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for frame, value in ((1, 0.25), (2, 2.0)):
        scene.frame_set(frame)
        light, what = node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
        np.testing.assert_allclose(light, value, rtol=1e-3)  # the frames were saved as half floats
        assert f"frame {frame}" in what
    scene.frame_set(3)
    with pytest.raises(sky.SkyError, match="frame 3"):
        node_mod.sky_light(vw, scene, depsgraph, LIGHT, np.array(obj.matrix_world))
