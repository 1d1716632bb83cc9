"""The node's image against the library: relit colour, transmittance, colour spaces, errors."""
from __future__ import annotations

import math

import bpy
import numpy as np
import pytest

import scenes
from blender_addon import cache, node as node_mod

# ACEScg (AP1, D60) to linear Rec.709 (D65, Bradford), the published matrix: an oracle outside OCIO.
AP1_TO_REC709 = np.array([[1.70505, -0.62179, -0.08326],
                          [-0.13026, 1.14080, -0.01055],
                          [-0.02400, -0.12897, 1.15297]])
#: The bound of the node's default precision (PreparedRelighter, float16 weights): |error| <= 2^-11 T l.
HALF = 2.0 ** -11


def _uniform_world(scene, rgb, strength=1.0):
    world = bpy.data.worlds.new("Flat")
    scene.world = world
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*rgb, 1.0)
    bg.inputs["Strength"].default_value = strength
    return world


def test_image_equals_library_relight_of_the_same_ltm_and_light(scene, ltm_file):
    path, ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("courtyard"), rotation_z=0.3)
    obj, _mat, vw = scenes.window(scene)
    vw.exposure = 0.5
    vw.filepath = path
    assert vw.status_level == "OK", vw.status
    assert "32x32" in vw.status and "HDRI 'courtyard.exr'" in vw.status
    depsgraph = bpy.context.evaluated_depsgraph_get()
    light, _ = node_mod.sky_light(vw, scene, depsgraph, ltm.geometry.light_size, np.array(obj.matrix_world))
    expected = ltm.relight(light * 2.0 ** 0.5)
    got = node_mod.read_image(vw)
    assert got.shape == (32, 32, 4)
    # Tolerance: the node's default half-precision weights (relative error <= 2^-11 of T l).
    np.testing.assert_allclose(got[..., :3], expected, rtol=HALF, atol=1e-7)
    # Alpha is the transmittance: each row's mass, averaged over channels.
    mass = ltm.band().sum(axis=(3, 4)).mean(axis=-1)
    np.testing.assert_allclose(got[..., 3], mass, rtol=1e-5, atol=1e-7)
    assert got[..., 3].min() == 0.0 and got[..., 3].max() > 0.3  # lead came and glass


def test_a_calibrated_window_relights_through_its_map(scene, tmp_path):
    """A window photographed in perspective through a lens that vignettes its corners to black: a
    measured (dense) map, NaN where a pixel sees no light plane. The node relights it as the
    library does, and those pixels stay black and clear of transmittance."""
    import vitrail

    H = np.array([[0.55, 0.03, -0.8], [-0.02, 0.5, 0.2], [0.004, 0.006, 1.0]])  # camera -> light, tilted
    persp = vitrail.BandGeometry(camera_size=(32, 32), light_size=(16, 16), window=5, homography=H)
    uv = persp.light_positions().astype(np.float32)
    ys, xs = np.mgrid[0:32, 0:32] + 0.5
    uv[np.hypot(xs - 16, ys - 16) > 19] = np.nan
    path = str(tmp_path / "tilted.exr")
    ltm = scenes.make_ltm(path, camera_to_light=uv)
    g = ltm.geometry
    assert g.map_kind == "dense" and 0 < g.blind_pixels < 32 * 32 / 4
    scenes.env_world(scene, scenes.hdri("courtyard"), rotation_z=0.3)
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    assert vw.status_level == "OK", vw.status
    depsgraph = bpy.context.evaluated_depsgraph_get()
    light, _ = node_mod.sky_light(vw, scene, depsgraph, g.light_size, np.array(obj.matrix_world))
    got = node_mod.read_image(vw)
    np.testing.assert_allclose(got[..., :3], ltm.relight(light), rtol=HALF, atol=1e-7)
    blind = ~g.light_mask()
    assert np.all(got[blind] == 0)
    assert got[~blind][..., 3].max() > 0.3


def test_full_precision_is_the_library_relight(scene, ltm_file):
    path, ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("courtyard"), rotation_z=0.3)
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    half = node_mod.read_image(vw)[..., :3]
    vw.precision = "FLOAT32"
    light, _ = node_mod.sky_light(vw, scene, bpy.context.evaluated_depsgraph_get(), ltm.geometry.light_size,
                                  np.array(obj.matrix_world))
    expected = ltm.relight(light)
    full = node_mod.read_image(vw)[..., :3]
    # Float32 storage of the same numbers (1e-6 relative), and half precision is not that exact.
    np.testing.assert_allclose(full, expected, rtol=1e-5, atol=1e-7)
    assert np.abs(half - expected).max() > np.abs(full - expected).max()
    assert np.all(np.abs(half - expected) <= HALF * expected + 1e-7)


def test_uniform_sky_gives_row_masses_times_colour(scene, ltm_file):
    path, ltm = ltm_file
    _uniform_world(scene, (0.2, 0.5, 1.0), strength=2.0)
    _obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    band = ltm.band()  # (H, W, C, w, w): independent of relight()
    expected = band.sum(axis=(3, 4)) * np.array([0.4, 1.0, 2.0], np.float32)
    np.testing.assert_allclose(node_mod.read_image(vw)[..., :3], expected, rtol=HALF, atol=1e-7)


def test_grey_ltm_sees_the_mean_of_the_sky(scene, tmp_path):
    """A one-channel LTM is relit by the sky's mean over RGB (white light) and shown grey."""
    path = str(tmp_path / "grey.exr")
    ltm = scenes.make_ltm(path, channels=1)
    scenes.env_world(scene, scenes.hdri("sunset"))
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    assert vw.status_level == "OK", vw.status
    depsgraph = bpy.context.evaluated_depsgraph_get()
    light, _ = node_mod.sky_light(vw, scene, depsgraph, ltm.geometry.light_size, np.array(obj.matrix_world))
    expected = ltm.relight(light.mean(axis=-1, keepdims=True))[..., 0]
    got = node_mod.read_image(vw)
    for c in range(3):
        np.testing.assert_allclose(got[..., c], expected, rtol=HALF, atol=1e-7)


def test_manual_level_relights_the_pyramid_level(scene, ltm_file):
    """Level k is the coarsened LTM relit from the light pooled to its size (not a shrunk full
    render): the library's own route, ltm.level(k) and pool_light, is the oracle."""
    import vitrail

    path, ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("city"))
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    full = node_mod.read_image(vw)
    assert full.shape == (32, 32, 4) and vw.lod_level == 0  # no camera: level 0
    vw.lod_mode = "MANUAL"
    vw.level_of_detail = 1
    small = node_mod.read_image(vw)
    assert small.shape == (16, 16, 4) and vw.lod_level == 1 and "level 1 of 2 (16x16), manual" in vw.status
    depsgraph = bpy.context.evaluated_depsgraph_get()
    light, _ = node_mod.sky_light(vw, scene, depsgraph, ltm.geometry.light_size, np.array(obj.matrix_world))
    expected = ltm.level(1).relight(vitrail.pool_light(light, 1))
    np.testing.assert_allclose(small[..., :3], expected, rtol=HALF, atol=1e-7)
    # Pooling keeps each row's mass: alpha is the box-filtered full-resolution alpha.
    np.testing.assert_allclose(small[..., 3], full[..., 3].reshape(16, 2, 16, 2).mean(axis=(1, 3)), atol=1e-6)
    # Beyond the pyramid (32x32 stops at 16x16): the coarsest level, and the status says so.
    vw.level_of_detail = 3
    assert node_mod.read_image(vw).shape == (16, 16, 4) and "asked 3; the pyramid has 2" in vw.status


def test_acescg_working_space_converts_to_and_from_the_ltm_space(scene, ltm_file):
    """A Blender 5 file working in ACEScg: the sky (ACEScg numbers) is turned into the LTM's
    Rec.709 before relighting and the relit image back into ACEScg."""
    path, ltm = ltm_file
    assert bpy.ops.wm.set_working_color_space(working_space="ACEScg", convert_colors=False) == {"FINISHED"}
    try:
        sky_ap1 = np.array([0.3, 0.6, 0.9])
        _uniform_world(scene, tuple(sky_ap1))
        _obj, _mat, vw = scenes.window(scene)
        vw.filepath = path
        assert "Linear Rec.709" in vw.status
        light_709 = AP1_TO_REC709 @ sky_ap1
        relit_709 = ltm.band().sum(axis=(3, 4)) * light_709
        expected = relit_709 @ np.linalg.inv(AP1_TO_REC709).T
        got = node_mod.read_image(vw)[..., :3]
        np.testing.assert_allclose(got, expected, rtol=2e-3, atol=2e-4)
        assert node_mod.image_of(vw).colorspace_settings.name == "ACEScg"
        # 'Raw' skips both conversions.
        vw.color_handling = "NONE"
        np.testing.assert_allclose(node_mod.read_image(vw)[..., :3], ltm.band().sum(axis=(3, 4)) * sky_ap1,
                                   rtol=HALF, atol=1e-7)
    finally:
        bpy.ops.wm.set_working_color_space(working_space="Linear Rec.709", convert_colors=False)


def test_colour_override_names_the_ltm_space(scene, ltm_file):
    path, ltm = ltm_file
    _uniform_world(scene, (0.5, 0.5, 0.5))
    _obj, _mat, vw = scenes.window(scene)
    vw.precision = "FLOAT32"  # what is tested is the conversion: no half-precision error mixed across channels
    vw.filepath = path
    rec709 = node_mod.read_image(vw)[..., :3]
    vw.color_handling = "OVERRIDE"
    vw.ltm_color_space = "ACEScg"
    assert "ACEScg" in vw.status
    import vitrail

    light = vitrail.convert_color_space(np.full((1, 1, 3), 0.5, np.float32), "Linear Rec.709", "ACEScg")[0, 0]
    relit = ltm.band().sum(axis=(3, 4)) * light
    expected = vitrail.convert_color_space(np.ascontiguousarray(relit, np.float32), "ACEScg", "Linear Rec.709")
    np.testing.assert_allclose(node_mod.read_image(vw)[..., :3], expected, rtol=1e-4, atol=1e-6)
    assert np.abs(expected - rec709).max() > 1e-3


@pytest.mark.parametrize("how", ["saved", "tiled"])
def test_window_recorded_in_acescg_relights_as_acescg(scene, tmp_path, how):
    """An LTM file whose weights are ACEScg (saved so, or recovered tile by tile in an ACEScg
    working space) is read as ACEScg with no override: the node converts the Rec.709 sky into
    ACEScg before relighting and the relit image back, against the same conversion done here."""
    import vitrail
    import vitrail.simulate as sim

    path = str(tmp_path / f"acescg_{how}.exr")
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=3)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=4).ltm
    if how == "saved":
        truth.save(path, color_space="ACEScg")
    else:
        L = sim.patterns("gaussian", 24, light_size=g.light_size, channels=1, seed=5)
        vitrail.recover_tiled(sim.observe(truth, L, noise=0.0, seed=6), L, g, path, tile=8,
                              color_space="ACEScg")
    ltm = vitrail.load(path)
    assert ltm.color_space == "ACEScg"
    scenes.env_world(scene, scenes.hdri("courtyard"))
    obj, _mat, vw = scenes.window(scene)
    vw.precision = "FLOAT32"
    vw.filepath = path
    assert vw.status_level == "OK" and "ACEScg" in vw.status, vw.status
    light, _ = node_mod.sky_light(vw, scene, bpy.context.evaluated_depsgraph_get(), g.light_size,
                                  np.array(obj.matrix_world))
    relit = ltm.relight(vitrail.convert_color_space(light, "Linear Rec.709", "ACEScg"))
    expected = vitrail.convert_color_space(relit, "ACEScg", "Linear Rec.709")
    got = node_mod.read_image(vw)[..., :3]
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)
    # Read as Rec.709 (the bug this guards against), the image would differ visibly.
    assert np.abs(ltm.relight(light) - got).max() > 1e-2 * got.max()


def test_only_what_changed_is_relit(scene, ltm_file):
    path, _ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("forest"))
    _obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    from blender_addon import handlers

    misses = cache.relit.misses
    assert handlers.relight_all(scene) == 0          # nothing changed: no relight, no image write
    assert cache.relit.misses == misses
    scene.frame_set(5)                                 # a static sky over frames: still nothing
    assert cache.relit.misses == misses
    vw.exposure = 1.0                                  # a property edit relights at once
    assert cache.relit.misses == misses + 1
    vw.exposure = 0.0                                  # and back: from the cache
    assert cache.relit.misses == misses + 1


@pytest.mark.parametrize("content, message", [(None, "not found"), (b"not an exr" * 20, "not a valid LTM file")])
def test_missing_or_corrupt_file_shows_an_error_and_the_render_completes(scene, ltm_file, tmp_path, content, message):
    path, _ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("forest"))
    obj, _mat, vw = scenes.window(scene)
    vw.filepath = path
    assert node_mod.read_image(vw)[..., 3].max() > 0
    bad = tmp_path / "broken.exr"
    if content is not None:
        bad.write_bytes(content)
    vw.filepath = str(bad)                             # must not raise
    assert vw.status_level == "ERROR" and message in vw.status, vw.status
    assert "error" in vw.draw_label()
    np.testing.assert_array_equal(node_mod.read_image(vw), 0.0)  # transparent black, not stale colour
    scenes.camera(scene, location=(0, -4, 1), rotation=(math.pi / 2, 0, 0), size=(16, 16))
    image = scenes.render(scene, samples=2)            # the render completes
    assert image.shape == (16, 16, 4) and np.all(np.isfinite(image))
    bpy.ops.vitrail.relight()                          # the operator reports, does not raise
    assert vw.status_level == "ERROR"


def test_dictionary_file_is_the_wrong_kind(scene, ltm_file, tmp_path):
    import vitrail

    path, ltm = ltm_file
    D = vitrail.learn_dictionary(ltm, atoms=8, shift=0, epochs=1, seed=1)
    dpath = str(tmp_path / "dict.exr")
    vitrail.save_dictionary_exr(D, dpath)
    _uniform_world(scene, (1, 1, 1))
    _obj, _mat, vw = scenes.window(scene)
    vw.filepath = dpath
    assert vw.status_level == "ERROR" and "wrong file type" in vw.status, vw.status


def test_saved_file_is_relit_on_load(scene, ltm_file, tmp_path):
    """The relit image is generated, not saved: load_post rebuilds it from the LTM and the sky."""
    path, _ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("interior"))
    _obj, mat, vw = scenes.window(scene)
    vw.filepath = path
    before = node_mod.read_image(vw)
    names = mat.name, vw.name
    blend = str(tmp_path / "cathedral.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.open_mainfile(filepath=blend) == {"FINISHED"}
    vw = bpy.data.materials[names[0]].node_tree.nodes[names[1]]
    assert vw.status_level == "OK", vw.status
    np.testing.assert_allclose(node_mod.read_image(vw), before, rtol=1e-6, atol=1e-7)
