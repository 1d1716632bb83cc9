"""The "Vitrail Window" shader node: a window's LTM relit from the sky behind it.

The node is a ShaderNodeCustomGroup. Its inner tree is an Image Texture node (interpolation
Linear, UV coordinates) reading a float image datablock owned by the node, feeding the group's
Color and Alpha outputs. Relighting writes that image: Color is the relit window y = T ℓ in the
scene's working space, Alpha its transmittance (the mean over channels of each LTM row's mass,
i.e. the window relit by a white sky, 0 on lead came). The image is an ordinary image texture,
so Cycles and EEVEE show the same thing, and the render never depends on Python at sample time.

The node relights one level of the LTM's level-of-detail pyramid (``lod``): in automatic mode the
level follows the window's footprint on the scene camera's image, so a distant window is relit,
stored and sampled at a fraction of the full size; in manual mode the level is chosen by hand.

Errors (missing file, wrong format, no world...) never raise out of the node: they are shown
in its UI (``status``) and the image is set transparent black, so renders still complete.
"""
from __future__ import annotations

import math
import os
import traceback
import uuid
from typing import Optional, Tuple

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty
from bpy.types import ShaderNodeCustomGroup

from . import cache, colour, lod, sky

NODE_IDNAME = "ShaderNodeVitrailWindow"
IMAGE_NODE = "Relit"
TREE_PREFIX = ".Vitrail Window"
IMAGE_PREFIX = "Vitrail Window"

#: Per-node state outside the blend file: uid → key of what the image holds now.
_image_keys: dict = {}
#: Levels larger than this many camera pixels are relit into reused buffers and not cached.
LARGE_IMAGE_PIXELS = 512 * 512
#: uid → the node's reused RGBA buffer (large windows).
_rgba_buffers: dict = {}


def _rgba_buffer(node, shape) -> np.ndarray:
    want = (int(shape[0]), int(shape[1]), 4)
    buf = _rgba_buffers.get(node.uid)
    if buf is None or buf.shape != want:
        buf = _rgba_buffers[node.uid] = np.empty(want, np.float32)
    return buf


def _on_edit(self, context):
    from . import handlers

    handlers.relight_node(self, context.scene if context else None)


def _color_space_items(self, context):
    items = [(n, n, f"Treat the LTM's weights as {n}") for n in colour.known_spaces()]
    _color_space_items.cache = items  # Blender needs the strings kept alive
    return items


class VitrailWindowNode(ShaderNodeCustomGroup):
    """A stained-glass window relit from the sky behind it (a VITRAIL light transport matrix)."""

    bl_idname = NODE_IDNAME
    bl_label = "Vitrail Window"
    bl_icon = "TEXTURE"
    bl_width_default = 260

    filepath: StringProperty(name="LTM File", subtype="FILE_PATH", update=_on_edit,
                             description="A VITRAIL light transport matrix (.exr, banded or coded)")
    sky_source: EnumProperty(
        name="Sky", update=_on_edit, default="WORLD",
        items=[("WORLD", "World", "The scene's World: an Environment Texture is sampled directly; any other "
                                  "world (Sky Texture...) is rendered as a small Cycles panorama"),
               ("IMAGE", "Image", "An HDRI or image sequence chosen here (equirectangular)")])
    sky_image: PointerProperty(name="Sky Image", type=bpy.types.Image, update=_on_edit,
                               description="Equirectangular HDRI, or image sequence (one frame per scene frame)")
    sky_rotation: FloatProperty(name="Rotation", subtype="ANGLE", default=0.0, update=_on_edit,
                                description="Rotation of the sky image about world Z (as a Mapping node's)")
    sky_strength: FloatProperty(name="Strength", default=1.0, min=0.0, soft_max=10.0, update=_on_edit,
                                description="Multiplier of the sky image")
    sequence_offset: IntProperty(name="Frame Offset", default=0, update=_on_edit,
                                 description="Image sequence frame = scene frame + offset")
    window_object: PointerProperty(name="Window", type=bpy.types.Object, update=_on_edit,
                                   description="The object whose transform places the window (default: the first "
                                               "object using this material)")
    field_of_view: FloatProperty(name="Field of View", subtype="ANGLE", default=math.radians(90.0),
                                 min=math.radians(1.0), max=math.radians(169.0), update=_on_edit,
                                 description="Horizontal angle of sky the light plane spans behind the window")
    exposure: FloatProperty(name="Exposure", default=0.0, soft_min=-10.0, soft_max=10.0, update=_on_edit,
                            description="Stops applied to the sky before relighting")
    lod_mode: EnumProperty(
        name="Level of Detail", update=_on_edit, default="AUTO",
        items=[("AUTO", "Automatic", "The level follows the window's footprint on the scene camera's image at the "
                                     "render resolution: 2^level LTM pixels per screen pixel, like a mipmap"),
               ("MANUAL", "Manual", "The level chosen below, wherever the camera is")])
    level_of_detail: IntProperty(name="Level", default=0, min=0, max=11, update=_on_edit,
                                 description="Manual level of the LTM's pyramid: camera and light sizes / 2^level "
                                             "(the coarsest level if the pyramid has fewer)")
    lod_bias: FloatProperty(name="LOD Bias", default=0.0, soft_min=-2.0, soft_max=2.0, update=_on_edit,
                            description="Added to log2(LTM pixels per screen pixel) before rounding down (automatic "
                                        "mode): negative keeps more detail, positive saves more time and memory")
    precision: EnumProperty(
        name="Precision", update=_on_edit, default="FLOAT16",
        items=[("FLOAT16", "Half", "Weights in half precision: relative error at most 2^-11 (about 0.05 %) of each "
                                   "relit pixel, the fastest for animation"),
               ("FLOAT32", "Full", "Weights in single precision: exactly the LTM")])
    sky_samples: IntProperty(name="Sky Samples", default=3, min=1, max=16, update=_on_edit,
                             description="Directions per light pixel, per axis, averaged over its footprint")
    render_samples: IntProperty(name="Panorama Samples", default=16, min=1, max=4096, update=_on_edit,
                                description="Cycles samples of the panorama rendered for procedural worlds")
    color_handling: EnumProperty(
        name="Colour", update=_on_edit, default="FILE",
        items=[("FILE", "From File", "Convert between the working space and the LTM file's colour space"),
               ("OVERRIDE", "Override", "Convert between the working space and the space chosen below"),
               ("NONE", "Raw", "No conversion: the light plane and the relit image use the working space's numbers")])
    ltm_color_space: EnumProperty(name="LTM Space", items=_color_space_items, update=_on_edit)

    uid: StringProperty(options={"HIDDEN"})
    # What the last relight chose and measured (shown in the UI; read by scripts and tests).
    # lod_footprint is -1 when it could not be measured (no camera...).
    lod_level: IntProperty(name="Level Used", default=0, options={"HIDDEN"})
    lod_footprint: FloatProperty(name="Footprint", default=-1.0, options={"HIDDEN"},
                                 description="Screen pixels per LTM camera pixel (the smaller over both axes)")
    status: StringProperty(name="Status", default="No LTM file")
    status_level: EnumProperty(items=[("INFO", "Info", ""), ("OK", "OK", ""), ("WARNING", "Warning", ""),
                                      ("ERROR", "Error", "")], default="INFO")

    @classmethod
    def poll(cls, ntree):
        return ntree.bl_idname == "ShaderNodeTree"

    # -- lifetime ---------------------------------------------------------------------------------
    def init(self, context):
        self.uid = uuid.uuid4().hex[:12]
        self.node_tree = _new_inner_tree(self.uid)

    def copy(self, node):
        self.uid = uuid.uuid4().hex[:12]
        self.node_tree = _new_inner_tree(self.uid)

    def free(self):
        # The inner tree and image are this node's own (copy() makes new ones): remove them with it.
        _image_keys.pop(self.uid, None)
        _rgba_buffers.pop(self.uid, None)
        tree = self.node_tree
        if tree is None:
            return
        image = image_of(self)
        self.node_tree = None
        if tree.name.startswith(TREE_PREFIX) and tree.name.endswith(self.uid):
            bpy.data.node_groups.remove(tree)
        if image is not None and image.name.startswith(IMAGE_PREFIX) and image.name.endswith(self.uid):
            bpy.data.images.remove(image)

    # -- UI ---------------------------------------------------------------------------------------
    def draw_buttons(self, context, layout):
        icon = {"OK": "CHECKMARK", "WARNING": "ERROR", "ERROR": "CANCEL"}.get(self.status_level, "INFO")
        box = layout.box()
        for i, line in enumerate(self.status.splitlines() or [""]):
            box.label(text=line, icon=icon if i == 0 else "BLANK1")
        layout.prop(self, "filepath", text="")
        layout.prop(self, "sky_source", expand=True)
        if self.sky_source == "IMAGE":
            layout.template_ID(self, "sky_image", open="image.open")
            row = layout.row(align=True)
            row.prop(self, "sky_rotation")
            row.prop(self, "sky_strength")
            if self.sky_image is not None and self.sky_image.source == "SEQUENCE":
                layout.prop(self, "sequence_offset")
        layout.prop(self, "window_object")
        layout.prop(self, "field_of_view")
        layout.prop(self, "exposure")
        row = layout.row(align=True)
        row.prop(self, "lod_mode", text="")
        if self.lod_mode == "MANUAL":
            row.prop(self, "level_of_detail")
        layout.prop(self, "color_handling")
        if self.color_handling == "OVERRIDE":
            layout.prop(self, "ltm_color_space", text="")
        layout.operator("vitrail.relight", text="Relight", icon="FILE_REFRESH")

    def draw_buttons_ext(self, context, layout):
        self.draw_buttons(context, layout)
        layout.prop(self, "lod_bias")
        layout.prop(self, "precision")
        layout.prop(self, "sky_samples")
        layout.prop(self, "render_samples")

    def draw_label(self):
        return "Vitrail Window" if self.status_level != "ERROR" else "Vitrail Window (error)"


def _new_inner_tree(uid: str):
    tree = bpy.data.node_groups.new(f"{TREE_PREFIX} {uid}", "ShaderNodeTree")
    tree.interface.new_socket(name="Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    tree.interface.new_socket(name="Alpha", in_out="OUTPUT", socket_type="NodeSocketFloat")
    out = tree.nodes.new("NodeGroupOutput")
    out.location = (300, 0)
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.name = tex.label = IMAGE_NODE
    tex.interpolation = "Linear"
    tex.extension = "EXTEND"
    tex.image = _new_image(f"{IMAGE_PREFIX} {uid}", 1, 1)
    tree.links.new(tex.outputs["Color"], out.inputs["Color"])
    tree.links.new(tex.outputs["Alpha"], out.inputs["Alpha"])
    return tree


def _new_image(name: str, width: int, height: int):
    image = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    # Colour and transmittance are independent channels: never premultiply one by the other.
    image.alpha_mode = "CHANNEL_PACKED"
    image.pixels.foreach_set(np.zeros(width * height * 4, np.float32))
    _set_image_space(image)
    return image


def _set_image_space(image) -> None:
    space = colour.working_space()
    try:
        if image.colorspace_settings.name != space:
            image.colorspace_settings.name = space
    except TypeError:  # a working space the image menu does not list: keep Blender's default
        pass


def image_of(node):
    """The image datablock a Vitrail Window node writes (None if its inner tree is gone)."""
    tree = node.node_tree
    if tree is None:
        return None
    tex = tree.nodes.get(IMAGE_NODE)
    return tex.image if tex is not None else None


def iter_nodes():
    """(material, node) for every Vitrail Window node in the file's materials."""
    for mat in bpy.data.materials:
        tree = mat.node_tree
        if tree is None:
            continue
        for node in tree.nodes:
            if node.bl_idname == NODE_IDNAME:
                yield mat, node


# ------------------------------------------------------------------------------------------------
# Relighting

def material_of(node):
    tree = node.id_data
    for mat in bpy.data.materials:
        if mat.node_tree == tree:
            return mat
    return None


def window_object(node, scene) -> Tuple[Optional[bpy.types.Object], str]:
    """The object placing the window, and a note when it was guessed or is missing."""
    if node.window_object is not None:
        return node.window_object, ""
    mat = material_of(node)
    users = []
    if mat is not None and scene is not None:
        users = sorted((o for o in scene.objects if any(s.material == mat for s in o.material_slots)),
                       key=lambda o: o.name)
    if not users:
        return None, "no object uses this material: the window faces world +Z"
    note = f"window: '{users[0].name}'" + (f" (first of {len(users)} users; set Window to choose)"
                                            if len(users) > 1 else "")
    return users[0], note


def _environment(image, working_space: str, footprint: float, samples: int,
                 frame: Optional[int] = None) -> Tuple[Optional[tuple], np.ndarray]:
    """An environment image's pixels, box-filtered to the light pixels' footprint (cached, with
    its mip, for files that did not change; generated, packed or edited images are read again)."""
    if frame is not None:  # an image sequence: the frame's own file
        path = sky.sequence_frame_path(bpy.path.abspath(image.filepath, library=image.library), frame)
        if not os.path.isfile(path):
            raise sky.SkyError(f"image sequence '{image.name}': frame {frame} ({path}) does not exist")
        space = image.colorspace_settings.name

        def _read():
            tmp = bpy.data.images.load(path, check_existing=False)
            try:
                tmp.colorspace_settings.name = space
                return sky.image_array(tmp, working_space)
            finally:
                bpy.data.images.remove(tmp)

        key = ("seq",) + cache.file_key(path) + (space, working_space)
    else:
        key = None
        if not (image.source == "GENERATED" or image.is_dirty or image.packed_file is not None):
            try:
                key = ("img", image.name_full, image.colorspace_settings.name, working_space) + \
                    cache.file_key(bpy.path.abspath(image.filepath, library=image.library))
            except OSError:
                key = None

        def _read():
            return sky.image_array(image, working_space)

    if key is None:
        return None, sky.prefilter(_read(), footprint, samples)
    key = key + ("mip", footprint, samples)
    return key, cache.panoramas.get(key, lambda: sky.prefilter(_read(), footprint, samples))


def _sampled(env_key, env, dirs_args, projection="EQUIRECTANGULAR", transform=None, translation=None):
    """ℓ sampled from an environment; cached by the environment's key and the lookup's inputs,
    so an unchanged frame does not redo the lookups (they dominate an update's cost)."""
    def _sample():
        light = sky.light_plane(env, *dirs_args, projection, transform, translation)
        light.setflags(write=False)  # shared through the cache
        return light

    if env_key is None:
        return _sample()
    matrix, light_size, fov, samples = dirs_args
    key = (env_key, np.asarray(matrix, np.float64).tobytes(), tuple(light_size), fov, samples, projection,
           None if transform is None else np.asarray(transform).tobytes(),
           None if translation is None else np.asarray(translation).tobytes())
    return cache.lights.get(key, _sample)


def sky_light(node, scene, depsgraph, light_size, matrix) -> Tuple[np.ndarray, str]:
    """ℓ (H_l, W_l, 3) in the working space for this node's sky, and what it came from."""
    fov = float(node.field_of_view)
    samples = int(node.sky_samples)
    ws = colour.working_space()
    dirs_args = (matrix, light_size, fov, samples)
    footprint = sky.pixel_angle(light_size, fov)
    if node.sky_source == "IMAGE":
        image = node.sky_image
        if image is None:
            raise sky.SkyError("Sky is 'Image' but no image is chosen")
        frame = scene.frame_current + node.sequence_offset if image.source == "SEQUENCE" else None
        env_key, env = _environment(image, ws, footprint, samples, frame)
        c, s = math.cos(node.sky_rotation), math.sin(node.sky_rotation)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        light = _sampled(env_key, env, dirs_args, "EQUIRECTANGULAR", rz) * float(node.sky_strength)
        what = f"image '{image.name}'" + (f" frame {frame}" if frame is not None else "")
        return light.astype(np.float32), what
    world = scene.world
    if world is None:
        raise sky.SkyError("the scene has no World: add one, or set Sky to Image")
    world_eval = world.evaluated_get(depsgraph) if depsgraph is not None else world
    plan = sky.plan_world(world_eval)
    h_l, w_l = light_size[1], light_size[0]
    if plan.kind == "constant":
        light = np.empty((h_l, w_l, 3), np.float32)
        light[...] = plan.color * plan.strength
        return light, f"World '{world.name}' (uniform colour)"
    if plan.kind == "environment":
        env_key, env = _environment(plan.image, ws, footprint, samples)
        light = _sampled(env_key, env, dirs_args, plan.projection, plan.transform, plan.translation)
        return (light * plan.strength).astype(np.float32), f"World '{world.name}' (HDRI '{plan.image.name}')"
    width = sky.panorama_width(light_size, fov, samples)
    # The panorama is rendered at the scene's frame, so an animated world's is keyed by the frame too
    # (its evaluated values may lag behind freshly inserted keyframes until the next frame change).
    frame = scene.frame_current if sky.is_animated(world) else None
    key = ("pano", sky.world_fingerprint(world_eval), frame, width, int(node.render_samples), ws)
    pano = cache.panoramas.get(key, lambda: sky.render_panorama(world, scene.frame_current, width,
                                                                  int(node.render_samples)))
    key = key + ("mip", footprint, samples)
    env = cache.panoramas.get(key, lambda: sky.prefilter(pano, footprint, samples))
    light = _sampled(key, env, dirs_args)
    return light, f"World '{world.name}' (Cycles panorama {width}x{width // 2})"


def evaluate(node, scene, depsgraph=None) -> Tuple[np.ndarray, tuple, str]:
    """(RGBA (H, W, 4) in Blender's row order, bottom first, or None when the node's image holds
    this key already; its cache key; a status line) for a node; raises on error."""
    if not node.filepath:
        raise FileNotFoundError("no LTM file: choose one")
    path = bpy.path.abspath(node.filepath)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"LTM file not found: {path}")
    ltm_key, loaded = cache.load_ltm(path)
    ltm = loaded.ltm
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    obj, note = window_object(node, scene)
    obj_eval = obj.evaluated_get(depsgraph) if obj is not None else None
    matrix = np.array(obj_eval.matrix_world) if obj_eval is not None else np.eye(4)
    choice = lod.choose(node, scene, depsgraph, obj_eval, loaded.pyramid)
    g = ltm.geometry
    light, what = sky_light(node, scene, depsgraph, g.light_size, matrix)
    ws = colour.working_space()
    if node.color_handling == "NONE":
        ltm_cs = ws
    else:
        ltm_cs = colour.ltm_space(loaded, node.ltm_color_space if node.color_handling == "OVERRIDE" else "")
    light = light * np.float32(2.0 ** node.exposure)
    l_in = colour.light_for_ltm(light, ltm.channels, ws, ltm_cs)
    level = choice.level
    # The camera is not in the key: moving it re-relights only when it changes the level.
    precision = node.precision.lower()
    key = (ltm_key, cache.array_key(l_in), level, precision, ws, ltm_cs)

    large = loaded.pixels(level) > LARGE_IMAGE_PIXELS

    def _relight():
        import vitrail

        # Level k: the coarsened LTM relit from the light plane pooled to its light size, through
        # the level's prepared relighter (kept across frames); large windows into reused buffers.
        relit = loaded.relight(l_in, level, precision, reuse=large)
        rgb = relit if ltm_cs == ws and relit.shape[-1] == 3 else colour.relit_for_blender(relit, ltm_cs, ws)
        # Written once, in Blender's row order (bottom first): the image upload then copies nothing.
        if large:
            return vitrail.pack_rgba(rgb, loaded.alphas[level], bottom_up=True, out=_rgba_buffer(node, rgb.shape))
        rgba = vitrail.pack_rgba(rgb, loaded.alphas[level], bottom_up=True)
        rgba.setflags(write=False)  # shared through the cache
        return rgba

    if _image_keys.get(node.uid) == key and image_of(node) is not None:
        rgba = None  # the image holds this frame already
    elif large:
        # Not cached: 16 MB a frame at a megapixel; fresh pages each frame cost more than packing.
        rgba = _relight()
    else:
        rgba = cache.relit.get(key, _relight)
    _set_lod_state(node, choice)
    w_c, h_c = g.camera_size
    status = (f"{w_c}x{h_c} from {g.light_size[0]}x{g.light_size[1]} light, {ltm.kind}, {ltm_cs}\nsky: {what}"
              f"\n{choice.how}")
    if note:
        status += "\n" + note
    return rgba, key, status


def _set_lod_state(node, choice) -> None:
    # Written only when changed: each write is a depsgraph update of the material's tree.
    footprint = -1.0 if choice.footprint is None else float(choice.footprint)
    if node.lod_level != choice.level:
        node.lod_level = choice.level
    if not math.isclose(node.lod_footprint, footprint, rel_tol=1e-6):
        node.lod_footprint = footprint


def write_image(node, rgba: np.ndarray, bottom_up: bool = False) -> None:
    """Stores an RGBA array in the node's image: row 0 at the top, or with ``bottom_up`` already in
    Blender's order (rows from the bottom, as ``evaluate`` makes them: no copy here)."""
    image = image_of(node)
    if image is None:
        node.node_tree = _new_inner_tree(node.uid or uuid.uuid4().hex[:12])
        image = image_of(node)
    h, w = rgba.shape[:2]
    if tuple(image.size) != (w, h):
        image.scale(w, h)
    _set_image_space(image)
    rows = rgba if bottom_up else rgba[::-1]
    image.pixels.foreach_set(np.ascontiguousarray(rows, dtype=np.float32).ravel())
    image.update()


def read_image(node) -> np.ndarray:
    """The node's image as (H, W, 4) float32, row 0 at the top (for tests and scripts)."""
    image = image_of(node)
    w, h = image.size
    buf = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)[::-1].copy()


def set_status(node, level: str, text: str) -> None:
    if node.status != text:
        node.status = text
    if node.status_level != level:
        node.status_level = level


def refresh(node, scene, depsgraph=None) -> bool:
    """Relights a node if its inputs changed; errors go to its status. True if the image changed."""
    if not node.uid:
        node.uid = uuid.uuid4().hex[:12]
    try:
        rgba, key, status = evaluate(node, scene, depsgraph)
    except Exception as exc:  # shown on the node, never raised into Blender's handlers or the render
        level, message = ("INFO", "No LTM file: choose one") if not node.filepath else ("ERROR", _describe(exc))
        set_status(node, level, message)
        if _image_keys.get(node.uid) != "error":
            image = image_of(node)
            if image is not None:
                write_image(node, np.zeros((max(1, image.size[1]), max(1, image.size[0]), 4), np.float32))
            _image_keys[node.uid] = "error"
        if os.environ.get("VITRAIL_DEBUG"):
            traceback.print_exc()
        return False
    set_status(node, "WARNING" if "no object uses" in status else "OK", status)
    if rgba is None or (_image_keys.get(node.uid) == key and image_of(node) is not None):
        return False
    write_image(node, rgba, bottom_up=True)
    _image_keys[node.uid] = key
    return True


def _describe(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, ImportError) or "vitrail" in (getattr(exc, "name", None) or "") or "_vitrail" in text:
        return f"the vitrail module cannot be imported ({text}): reinstall the extension"
    try:
        import vitrail
        format_error = vitrail.FormatError
    except Exception:  # a broken install: the message below still says what failed
        format_error = ()
    if isinstance(exc, FileNotFoundError):
        return text if text.startswith(("LTM", "no LTM")) else f"file not found: {text}"
    if isinstance(exc, format_error):
        return f"not a valid LTM file: {text}"
    if isinstance(exc, OSError):
        return f"cannot read: {text}"
    if isinstance(exc, TypeError) and "not a light transport matrix" in text:
        return f"wrong file type: {text}"
    if isinstance(exc, sky.SkyError):
        return f"sky: {text}"
    return f"{type(exc).__name__}: {text}"


def menu_draw(self, context):
    op = self.layout.operator("node.add_node", text="Vitrail Window", icon="TEXTURE")
    op.type = NODE_IDNAME
    op.use_transform = True


CLASSES = (VitrailWindowNode,)
