"""A small cathedral interior, built with bpy: a nave with a tiled floor, two rows of pillars,
a rose window in the west wall and lancet windows in the side walls, a camera moving slowly
down the nave and a World whose HDRI turns over the day.

The nave is closed: the only light inside comes from the windows. Each window is a mesh
whose material emits the glass's transmitted light, ``T l`` relit from the sky behind it —
either through the add-on's "Vitrail Window" node (``blender_addon``), or, where the add-on is
not available, through an ordinary Image Texture whose pixels the caller fills with
``ltm.relight`` of the same sky (:func:`set_window_image`).

Coordinates (metres, Z up): the nave spans x in [-W/2, W/2], y in [0, L], z in [0, H]; the west
wall (rose) is at y = 0, the camera looks west (-Y). A window's outward normal points from the
nave to the outside; ``r = normal x up`` is the right of a visitor looking out, and the
window's image column 0 is at the visitor's left, row 0 at the top (the library's layout).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

import bpy
import bmesh
from mathutils import Vector

from .windows import NaveSpec, Vec3, WindowSpec, default_windows  # noqa: F401 (re-exported)


@dataclass
class SceneSpec:
    """Everything :func:`build` needs. ``sky_rotation`` and ``camera_y`` are per-frame lists."""

    windows: List[WindowSpec]
    hdri_path: str
    sky_rotation: List[float]                  # radians, one per frame
    camera_y: List[float]                      # metres, one per frame
    window_pixels: Tuple[int, int] = (96, 96)  # (W_c, H_c) of the window image
    emission: float = 1.0                      # emission strength multiplying the relit image
    light_gain: float = 1.0                    # extra strength of the light the windows throw into the
                                               # nave (rays other than camera rays); 1 is physical
    resolution: Tuple[int, int] = (320, 180)
    samples: int = 24
    denoise: bool = True
    exposure: float = 0.0
    camera_z: float = 1.7
    camera_pitch_deg: float = 14.0
    lens_mm: float = 14.0
    nave: NaveSpec = field(default_factory=NaveSpec)
    ltm_path: Optional[str] = None             # for the Vitrail Window node
    use_vitrail_node: bool = False
    fov: float = 70.0                          # degrees of sky behind a window (the light plane's width)


# --------------------------------------------------------------------------------------------
# meshes

def _mesh_object(name: str, verts, faces, uvs=None, material=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(v) for v in verts], [], [tuple(f) for f in faces])
    if uvs is not None:
        layer = me.uv_layers.new(name="UVMap")
        for poly in me.polygons:
            for li in poly.loop_indices:
                layer.data[li].uv = uvs[me.loops[li].vertex_index]
    me.validate()
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    if material is not None:
        obj.data.materials.append(material)
    return obj


def _box(name: str, lo: Vec3, hi: Vec3, material):
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for v in bm.verts:
        v.co = Vector(lo + (np.asarray(v.co) + 0.5) * (hi - lo))
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    obj.data.materials.append(material)
    return obj


def _cylinder(name: str, centre: Vec3, radius: float, height: float, material, segments: int = 24):
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, cap_tris=False, segments=segments, radius1=radius,
                          radius2=radius, depth=height)
    for f in bm.faces:
        f.smooth = True
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new(name, me)
    obj.location = (centre[0], centre[1], centre[2] + height / 2)
    bpy.context.scene.collection.objects.link(obj)
    obj.data.materials.append(material)
    return obj


def _outline(w: WindowSpec, segments: int = 64) -> np.ndarray:
    """The opening's outline in window coordinates (a along the visitor's right, b up), metres."""
    if w.kind == "rose":
        t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        return np.stack([0.5 * w.width * np.cos(t), 0.5 * w.height * np.sin(t)], 1)
    if w.kind == "lancet":
        half = w.width / 2
        arch = w.width * math.sqrt(3) / 2       # equilateral arch: each arc's radius is the span
        spring = w.height / 2 - arch
        n = segments // 4
        right = [(half - w.width * (1 - math.cos(t)), spring + w.width * math.sin(t))
                 for t in np.linspace(0, np.pi / 3, n)]         # centred on the left springing
        left = [(-half + w.width * (1 - math.cos(t)), spring + w.width * math.sin(t))
                for t in np.linspace(np.pi / 3, 0, n)[1:]]      # centred on the right springing
        return np.array([(-half, -w.height / 2), (half, -w.height / 2)] + right + left)
    raise ValueError(f"window {w.name}: unknown kind {w.kind!r} (expected 'rose' or 'lancet')")


def _window_mesh(w: WindowSpec, material):
    """A flat n-gon (fan-triangulated) facing into the nave, UV-mapped onto w.uv_rect.

    The object's local frame is the one the Vitrail Window node reads: local +X the visitor's
    right, +Y up, +Z the front face's normal (into the nave), the sky along local -Z."""
    from mathutils import Matrix

    ab = _outline(w)
    verts = [(0.0, 0.0, 0.0)] + [(float(a), float(b), 0.0) for a, b in ab]
    u0, v0, u1, v1 = w.uv_rect
    # Blender's v runs bottom to top; uv_rect's v is measured from the image top.
    def uv(a, b):
        return (u0 + (a / w.width + 0.5) * (u1 - u0), 1.0 - (v0 + (0.5 - b / w.height) * (v1 - v0)))
    uvs = [uv(0.0, 0.0)] + [uv(a, b) for a, b in ab]
    n = len(ab)
    faces = [(0, 1 + i, 1 + (i + 1) % n) for i in range(n)]   # counter-clockwise in XY: normal +Z
    obj = _mesh_object(w.name, verts, faces, uvs, material)
    r, up, into = np.asarray(w.right, float), np.asarray(w.up, float), -np.asarray(w.normal, float)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, up, into, np.asarray(w.centre, float)
    obj.matrix_world = Matrix(m.tolist())
    return obj


def _annulus(name: str, w: WindowSpec, r_in: float, r_out: float, depth: float, material, segments: int = 64):
    """A flat stone ring in front of a rose window (tracery), ``depth`` metres into the nave."""
    c = np.asarray(w.centre, float) - np.asarray(w.normal, float) * depth
    r, up = np.asarray(w.right, float), np.asarray(w.up, float)
    t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = [c + rr * (np.cos(a) * r + np.sin(a) * up) for rr in (r_in, r_out) for a in t]
    faces = [(i, (i + 1) % segments, segments + (i + 1) % segments, segments + i) for i in range(segments)]
    return _mesh_object(name, verts, faces, None, material)


def _spoke(name: str, w: WindowSpec, angle: float, r0: float, r1: float, thickness: float, depth: float, material):
    c = np.asarray(w.centre, float) - np.asarray(w.normal, float) * depth
    r, up = np.asarray(w.right, float), np.asarray(w.up, float)
    d = np.cos(angle) * r + np.sin(angle) * up
    p = -np.sin(angle) * r + np.cos(angle) * up
    h = thickness / 2
    verts = [c + d * r0 - p * h, c + d * r1 - p * h, c + d * r1 + p * h, c + d * r0 + p * h]
    return _mesh_object(name, verts, [(0, 1, 2, 3)], None, material)


# --------------------------------------------------------------------------------------------
# materials

def _node_tree(owner):
    if hasattr(owner, "use_nodes") and not owner.use_nodes:
        owner.use_nodes = True  # deprecated in Blender 5.0 (node trees are always used) but harmless
    return owner.node_tree


def _stone(name: str, colour, roughness=0.8, checker: Optional[float] = None):
    mat = bpy.data.materials.new(name)
    nt = _node_tree(mat)
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if checker is not None:   # floor tiles: two neutral greys, so colour on the floor comes from the glass
        tex = nt.nodes.new("ShaderNodeTexChecker")
        tex.inputs["Color1"].default_value = (*colour, 1.0)
        tex.inputs["Color2"].default_value = (*(0.7 * np.asarray(colour)), 1.0)
        tex.inputs["Scale"].default_value = checker
        nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _emission_strength(nt, emission: float, light_gain: float):
    """Strength socket value: ``emission`` for camera rays, ``emission * light_gain`` for the rest.

    A light_gain above 1 is a lighting artist's cheat (the glass keeps its colours in view while
    its light reads on the floor); 1 keeps the scene physical."""
    if light_gain == 1.0:
        return None
    path = nt.nodes.new("ShaderNodeLightPath")
    mix = nt.nodes.new("ShaderNodeMath")
    mix.operation = "MULTIPLY_ADD"                  # is_camera * (1 - gain) E + gain E
    mix.inputs[1].default_value = (1.0 - light_gain) * emission
    mix.inputs[2].default_value = light_gain * emission
    nt.links.new(path.outputs["Is Camera Ray"], mix.inputs[0])
    return mix.outputs["Value"]


def _image_window_material(w: WindowSpec, pixels: Tuple[int, int], emission: float, light_gain: float = 1.0):
    """Emission = Image Texture (the relit window, filled per frame) x strength."""
    img = bpy.data.images.new(f"{w.name}_relit", pixels[0], pixels[1], float_buffer=True, alpha=False)
    img.colorspace_settings.name = "Linear Rec.709"
    mat = bpy.data.materials.new(f"{w.name}_glass")
    nt = _node_tree(mat)
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Linear"
    tex.extension = "EXTEND"
    em.inputs["Strength"].default_value = emission
    strength = _emission_strength(nt, emission, light_gain)
    if strength is not None:
        nt.links.new(strength, em.inputs["Strength"])
    nt.links.new(tex.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat, img


def _vitrail_node_material(w: WindowSpec, spec: SceneSpec):
    """Emission driven by the add-on's Vitrail Window node: the LTM file relit from the World."""
    mat = bpy.data.materials.new(f"{w.name}_glass")
    nt = _node_tree(mat)
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    node = nt.nodes.new("ShaderNodeVitrailWindow")
    node.sky_source = "WORLD"
    node.field_of_view = math.radians(spec.fov)
    node.exposure = 0.0
    node.level_of_detail = 0
    em.inputs["Strength"].default_value = spec.emission
    strength = _emission_strength(nt, spec.emission, spec.light_gain)
    if strength is not None:
        nt.links.new(strength, em.inputs["Strength"])
    nt.links.new(node.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat, node


# --------------------------------------------------------------------------------------------
# the scene

def _world(spec: SceneSpec):
    world = bpy.data.worlds.new("Sky")
    nt = _node_tree(world)
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    coord = nt.nodes.new("ShaderNodeTexCoord")
    mapping = nt.nodes.new("ShaderNodeMapping")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(spec.hdri_path, check_existing=True)
    bg = nt.nodes.new("ShaderNodeBackground")
    out = nt.nodes.new("ShaderNodeOutputWorld")
    nt.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    rot = mapping.inputs["Rotation"]
    for f, angle in enumerate(spec.sky_rotation, start=1):
        rot.default_value = (0.0, 0.0, float(angle))
        rot.keyframe_insert("default_value", frame=f)
    # The nave is closed: the World is never seen nor lets light in, so Cycles need not importance-
    # sample it (that map is rebuilt each frame as the rotation changes).
    world.cycles.sampling_method = "NONE"
    bpy.context.scene.world = world
    return world, mapping


def _camera(spec: SceneSpec):
    cam = bpy.data.cameras.new("Camera")
    cam.lens = spec.lens_mm
    cam.clip_end = 200.0
    obj = bpy.data.objects.new("Camera", cam)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = (math.radians(90.0 + spec.camera_pitch_deg), 0.0, math.radians(180.0))  # looks west (-Y)
    for f, y in enumerate(spec.camera_y, start=1):
        obj.location = (0.0, float(y), spec.camera_z)
        obj.keyframe_insert("location", frame=f)
    bpy.context.scene.camera = obj
    return obj


def build(spec: SceneSpec) -> Dict[str, object]:
    """Builds the cathedral in a fresh, empty Blender session. Returns {"camera", "world_mapping",
    "images": {window name: bpy Image} (Image Texture mode) or "nodes": {name: node} (add-on mode)}."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if spec.use_vitrail_node:
        register_addon()
    scene = bpy.context.scene
    nave = spec.nave
    W, L, H, t = nave.width, nave.length, nave.height, nave.wall
    stone = _stone("stone", (0.52, 0.50, 0.47))
    floor = _stone("floor", (0.62, 0.61, 0.59), roughness=0.45, checker=8.0)
    dark = _stone("tracery", (0.25, 0.24, 0.23))

    _box("floor", (-W / 2 - t, -t, -t), (W / 2 + t, L + t, 0.0), floor)
    _box("vault", (-W / 2 - t, -t, H), (W / 2 + t, L + t, H + t), stone)
    _box("wall_west", (-W / 2 - t, -t, 0.0), (W / 2 + t, 0.0, H), stone)
    _box("wall_east", (-W / 2 - t, L, 0.0), (W / 2 + t, L + t, H), stone)
    _box("wall_south", (W / 2, -t, 0.0), (W / 2 + t, L + t, H), stone)
    _box("wall_north", (-W / 2 - t, -t, 0.0), (-W / 2, L + t, H), stone)
    for i, y in enumerate(nave.pillar_y):
        for side in (-1, 1):
            _cylinder(f"pillar_{'S' if side > 0 else 'N'}{i + 1}", (side * nave.pillar_x, y, 0.0),
                      nave.pillar_radius, H, stone)
    # Arcade beams over the pillars: they shade the aisles and read as a nave.
    for side in (-1, 1):
        _box(f"arcade_{'S' if side > 0 else 'N'}", (side * nave.pillar_x - 0.3, 0.0, 9.3),
             (side * nave.pillar_x + 0.3, L, 10.0), stone)

    result: Dict[str, object] = {"images": {}, "nodes": {}}
    result["world"], result["world_mapping"] = _world(spec)   # before the windows: the node reads it
    for w in spec.windows:
        if spec.use_vitrail_node:
            mat, node = _vitrail_node_material(w, spec)
            result["nodes"][w.name] = node
        else:
            mat, img = _image_window_material(w, spec.window_pixels, spec.emission, spec.light_gain)
            result["images"][w.name] = img
        obj = _window_mesh(w, mat)
        if spec.use_vitrail_node:   # the World and the window's frame are set: now load and relight
            node.window_object = obj
            node.filepath = spec.ltm_path
        if w.kind == "rose":   # stone tracery: an outer frame, a hub and twelve spokes
            R = w.width / 2
            _annulus("rose_frame", w, R - 0.02, R + 0.35, 0.03, dark)
            _annulus("rose_hub", w, 0.16 * R, 0.24 * R, 0.03, dark)
            for k in range(12):
                _spoke(f"rose_spoke_{k}", w, 2 * np.pi * k / 12, 0.24 * R, R, 0.09, 0.03, dark)

    result["camera"] = _camera(spec)

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = spec.samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.use_denoising = bool(spec.denoise)
    if spec.denoise:
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
    # Five emissive meshes: the light tree costs more than it saves here (measured 2x per frame).
    scene.cycles.use_light_tree = False
    scene.cycles.max_bounces = 4
    scene.cycles.diffuse_bounces = 2
    scene.cycles.glossy_bounces = 2
    scene.cycles.transmission_bounces = 2
    scene.cycles.volume_bounces = 0
    scene.cycles.transparent_max_bounces = 2
    scene.cycles.blur_glossy = 1.0       # filter glossy: less fireflies from small bright windows
    scene.cycles.sample_clamp_indirect = 10.0
    scene.render.resolution_x, scene.render.resolution_y = spec.resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "AgX"
    scene.view_settings.exposure = spec.exposure
    scene.frame_start, scene.frame_end = 1, len(spec.camera_y)
    return result


def register_addon() -> None:
    """Registers the repository's Blender add-on (blender_addon/) in this bpy session, once."""
    import os
    import sys

    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if repo not in sys.path:
        sys.path.insert(0, repo)
    import blender_addon
    from blender_addon import node as node_mod

    if not node_mod.VitrailWindowNode.is_registered:
        blender_addon.register()


def addon_registered() -> bool:
    try:
        from blender_addon import node as node_mod
    except ImportError:
        return False
    return bool(node_mod.VitrailWindowNode.is_registered)


def node_image(node) -> Optional[np.ndarray]:
    """The relit image a Vitrail Window node holds now, ``(H, W, 3)`` row 0 at the top."""
    from blender_addon import node as node_mod

    img = node_mod.image_of(node)
    if img is None or img.size[0] == 0:
        return None
    w, h = img.size
    px = np.empty(w * h * img.channels, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, img.channels)[::-1, :, :3].copy()


def set_window_image(img, rgb: np.ndarray) -> None:
    """Fills a window's Image Texture with a relit image ``(H, W, 3)`` (row 0 = top)."""
    h, w = img.size[1], img.size[0]
    if rgb.shape[:2] != (h, w):
        raise ValueError(f"set_window_image: {img.name} is {w}x{h}, got an image of shape {rgb.shape}")
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = np.clip(rgb, 0.0, None)
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender's rows start at the bottom
    img.update()


def project(scene, camera, point: Vec3) -> Optional[Tuple[float, float]]:
    """Pixel (x, y) of a world point in the rendered frame, row 0 at the top, or None behind the camera."""
    from bpy_extras.object_utils import world_to_camera_view

    co = world_to_camera_view(scene, camera, Vector(point))
    if co.z <= 0:
        return None
    rx, ry = scene.render.resolution_x, scene.render.resolution_y
    return float(co.x * rx), float((1.0 - co.y) * ry)
