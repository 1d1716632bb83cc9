"""Scene builders and Cycles oracles shared by the add-on tests (bpy 5.0.1, Cycles on the CPU)."""
from __future__ import annotations

import math
import os
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import bpy  # noqa: E402


def hdri(name: str = "forest") -> str:
    """A real HDRI bundled with bpy (1024x512 OpenEXR)."""
    return os.path.join(bpy.utils.system_resource("DATAFILES"), "studiolights", "world", f"{name}.exr")


def make_ltm(path: str, camera=(32, 32), light=(16, 16), window=5, channels=3, seed=1, **camera_to_light):
    """A small simulated stained-glass LTM saved to ``path``; returns the Ltm. ``camera_to_light``:
    a map for BandGeometry (``homography=`` or ``camera_to_light=``), else the default scaling."""
    import vitrail
    import vitrail.simulate as sim

    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window, **camera_to_light)
    ltm = sim.glass(g, channels=channels, seed=seed, pane_size=10).ltm
    ltm.save(path)
    return vitrail.load(path)


def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    return scene


def env_world(scene, image_path: str, rotation_z: float = 0.0, strength: float = 1.0,
              projection: str = "EQUIRECTANGULAR"):
    """A World: Environment Texture (through Texture Coordinate ▸ Mapping) ▸ Background."""
    world = bpy.data.worlds.new("Sky")
    scene.world = world
    nt = world.node_tree
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(image_path, check_existing=True)
    env.projection = projection
    mapping = nt.nodes.new("ShaderNodeMapping")
    coords = nt.nodes.new("ShaderNodeTexCoord")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, rotation_z)
    nt.links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    bg = nt.nodes["Background"]
    bg.inputs["Strength"].default_value = strength
    world.cycles.sampling_method = "NONE"  # camera rays only: no importance map to build
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    return world, mapping


def sky_world(scene):
    """A World with Blender's procedural Sky Texture."""
    world = bpy.data.worlds.new("Procedural")
    scene.world = world
    nt = world.node_tree
    sky = nt.nodes.new("ShaderNodeTexSky")
    nt.links.new(sky.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    return world, sky


def window(scene, location=(0.0, 0.0, 1.0), rotation=(math.pi / 2, 0.0, 0.0), size=2.0):
    """A window: a plane stood up (facing -Y, the sky behind it along +Y) with a material whose
    surface emits the Vitrail Window's colour; returns (object, material, node)."""
    from blender_addon import node as node_mod

    mesh = bpy.data.meshes.new("Window")
    h = size / 2
    mesh.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, co in zip(uv.data, [(0, 0), (1, 0), (1, 1), (0, 1)]):
        loop.uv = co
    obj = bpy.data.objects.new("Window", mesh)
    obj.location = location
    obj.rotation_euler = rotation
    scene.collection.objects.link(obj)
    mat = bpy.data.materials.new("Stained Glass")
    obj.data.materials.append(mat)
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    emit = nt.nodes.new("ShaderNodeEmission")
    vw = nt.nodes.new(node_mod.NODE_IDNAME)
    nt.links.new(vw.outputs["Color"], emit.inputs["Color"])
    nt.links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return obj, mat, vw


def camera(scene, obj_matrix=None, location=None, rotation=None, lens_type="PERSP", fov=None,
           ortho_scale=None, size=(16, 16)):
    cam = bpy.data.cameras.new("Cam")
    cam.type = lens_type
    cam.sensor_fit = "HORIZONTAL"
    if fov is not None:
        cam.angle = fov
    if ortho_scale is not None:
        cam.ortho_scale = ortho_scale
    cam.clip_start = 0.001
    ob = bpy.data.objects.new("Cam", cam)
    scene.collection.objects.link(ob)
    if obj_matrix is not None:
        ob.matrix_world = obj_matrix
    if location is not None:
        ob.location = location
    if rotation is not None:
        ob.rotation_euler = rotation
    scene.camera = ob
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    return ob


def render(scene, samples: int = 16) -> np.ndarray:
    """Renders the scene with Cycles (CPU); returns the linear RGBA image (H, W, 4), row 0 at the top."""
    scene.cycles.samples = samples
    fd, path = tempfile.mkstemp(suffix=".exr")
    os.close(fd)
    try:
        assert "FINISHED" in bpy.ops.render.render(write_still=False)
        bpy.data.images["Render Result"].save_render(path, scene=scene)
        return read_exr(path)
    finally:
        os.remove(path)


def read_exr(path: str) -> np.ndarray:
    img = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = img.size
        buf = np.empty(w * h * img.channels, np.float32)
        img.pixels.foreach_get(buf)
        return buf.reshape(h, w, img.channels)[::-1].copy()
    finally:
        bpy.data.images.remove(img)


def light_plane_by_cycles(scene, window_obj, light_size, fov, samples=64) -> np.ndarray:
    """The oracle of the light plane: what a Cycles camera at the window, turned like it (looking
    along its local -Z, +Y up) with the node's field of view, sees of the world, one pixel per
    light pixel (box filter). Hides every object while it renders."""
    hidden = [o for o in scene.objects if not o.hide_render]
    for o in hidden:
        o.hide_render = True
    old_cam = scene.camera
    old_size = (scene.render.resolution_x, scene.render.resolution_y)
    loc, rot, _scale = window_obj.matrix_world.decompose()
    import mathutils

    m = mathutils.Matrix.LocRotScale(loc, rot, None)
    cam = camera(scene, obj_matrix=m, fov=fov, size=light_size)
    try:
        return render(scene, samples)[..., :3]
    finally:
        scene.camera = old_cam
        cam_data = cam.data
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
        for o in hidden:
            o.hide_render = False
        scene.render.resolution_x, scene.render.resolution_y = old_size
