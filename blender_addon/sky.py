"""The sky behind a window: the illumination plane ℓ an LTM is relit with.

The light plane model
---------------------
The LTM's light plane is a virtual screen far behind the window (parallax-free), seen through the
window from the front. The window object's local frame gives its axes: local +X is the plane's
right, local +Y its up, and the front face's normal +Z points at the viewer, so the sky lies
along local −Z. Light pixel (i, j) — column i, row j, row 0 at the top, centre (i + ½, j + ½) —
looks along the world direction

    d = normalize(a·X + b·Y − Z),  a = (2(i + ½)/W_l − 1)·tan(fov/2),
                                  b = (1 − 2(j + ½)/H_l)·tan(fov/2)·H_l/W_l,

X, Y, Z being the window's world-space axes (orthonormalised ``matrix_world`` columns) and fov the
node's horizontal field of view. A light pixel's value is the mean radiance over ``samples²``
directions stratified over its footprint, read from a copy of the environment box-filtered down
to about that footprint (so a 1024-wide HDRI does not alias into a 16² plane). This is the
library's one light-plane model (``vitrail.simulate.sample_light_plane`` with normal −Z and up
+Y, ``prefilter_environment``): the node, the demo and the simulations sample skies alike.

Sky sources
-----------
* the World, when its surface is a Background fed by an Environment Texture (optionally through
  a Mapping node from Generated/unlinked coordinates), or a plain colour: the HDRI is sampled
  directly, with the Mapping node's transform and the Background strength, exactly as Cycles
  looks it up (equirectangular or mirror ball);
* any other World (Sky Texture, gradients, node setups): a small equirectangular panorama of the
  world is rendered with Cycles in a temporary scene at the current frame, cached by a
  fingerprint of the evaluated world, and sampled;
* an image chosen on the node (an HDRI or an image sequence), with a rotation about world Z and
  a strength.

Every sampler returns float32 arrays in Blender's scene-linear working space.
"""
from __future__ import annotations

import hashlib
import math
import os
import re
from typing import Optional, Tuple

import numpy as np

TAU = 2.0 * math.pi


class SkyError(RuntimeError):
    """The sky cannot be evaluated (no world, an image that cannot be read...)."""


# ------------------------------------------------------------------------------------------------
# Geometry of the light plane

def window_axes(matrix_world) -> np.ndarray:
    """(3, 3) orthonormal world-space axes [X, Y, Z] (as rows) of a window's local frame."""
    m = np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)[:3, :3]
    x, y = m[:, 0], m[:, 1]
    nx = np.linalg.norm(x)
    if not nx > 1e-12:
        raise SkyError("the window object's matrix is degenerate (zero scale on X)")
    x = x / nx
    y = y - x * float(x @ y)
    ny = np.linalg.norm(y)
    if not ny > 1e-12:
        raise SkyError("the window object's matrix is degenerate (X and Y axes parallel)")
    y = y / ny
    z = np.cross(x, y)  # right-handed, whatever the sign of the object's scale
    return np.stack([x, y, z])


def window_view(matrix_world) -> Tuple[np.ndarray, np.ndarray]:
    """(normal, up) of the library's window view for a window object: the sky lies along local
    −Z and the light plane's up is local +Y (so its right is local +X)."""
    axes = window_axes(matrix_world)
    return -axes[2], axes[1]


def pixel_angle(light_size: Tuple[int, int], fov: float) -> float:
    """Angular size (radians) of a light pixel at the plane's centre."""
    return fov / max(1, int(light_size[0]))


def prefilter(image: np.ndarray, footprint: float, samples: int) -> np.ndarray:
    """The environment box-filtered to a light-plane sample's footprint (``footprint`` radians per
    light pixel, ``samples`` per axis): the library's ``prefilter_environment``."""
    import vitrail.simulate

    return vitrail.simulate.prefilter_environment(image, footprint, samples)


def light_plane(env: np.ndarray, matrix_world, light_size: Tuple[int, int], fov: float, samples: int = 1,
                projection: str = "EQUIRECTANGULAR", transform: Optional[np.ndarray] = None,
                translation: Optional[np.ndarray] = None) -> np.ndarray:
    """ℓ (H_l, W_l, 3) behind a window object, sampled from ``env`` by the library
    (``vitrail.simulate.sample_light_plane``, the module doc's model): ``samples²`` directions per
    light pixel; ``transform`` / ``translation`` are the world's Mapping node (direction → lookup)."""
    import vitrail.simulate

    w_l, h_l = int(light_size[0]), int(light_size[1])
    if w_l < 1 or h_l < 1:
        raise SkyError(f"light plane size must be positive, got {w_l}x{h_l}")
    if not 0.0 < fov < math.radians(170.0):
        raise SkyError(f"field of view must lie in (0, 170) degrees, got {math.degrees(fov):.3g}")
    normal, up = window_view(matrix_world)
    return vitrail.simulate.sample_light_plane(env, (w_l, h_l), normal=normal, up=up, fov=math.degrees(fov),
                                               samples=max(1, int(samples)), transform=transform,
                                               translation=translation, projection=projection.lower())


# ------------------------------------------------------------------------------------------------
# Reading Blender images

def image_array(image, working_space: str) -> np.ndarray:
    """An image datablock's pixels as (H, W, 3) float32 in the working space, row 0 at the top.

    Float buffers are scene linear already; byte images are linearised from their colour space.
    """
    w, h = int(image.size[0]), int(image.size[1])
    if w == 0 or h == 0:
        where = bpy_path(image)
        raise SkyError(f"image '{image.name}' ({where}) has no pixels: missing or unreadable file")
    channels = int(image.channels)
    buf = np.empty(w * h * channels, dtype=np.float32)
    image.pixels.foreach_get(buf)
    arr = buf.reshape(h, w, channels)[::-1]
    if channels == 1:
        arr = np.repeat(arr, 3, axis=-1)
    rgb = np.ascontiguousarray(arr[..., :3], dtype=np.float32)
    if not image.is_float:
        space = image.colorspace_settings.name
        if space and space != "Non-Color" and not getattr(image.colorspace_settings, "is_data", False):
            from . import colour

            rgb = colour.convert(rgb, space, working_space)
    if not np.all(np.isfinite(rgb)):
        rgb = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
    # Filtered HDRIs can hold tiny negative values; radiance (and the library's maps) is >= 0.
    return np.maximum(rgb, 0.0, out=rgb)


def bpy_path(image) -> str:
    try:
        import bpy

        return bpy.path.abspath(image.filepath, library=image.library) or "generated"
    except Exception:
        return getattr(image, "filepath", "") or "generated"


_SEQ_DIGITS = re.compile(r"(\d+)(?!.*\d)")


def sequence_frame_path(path: str, frame: int) -> str:
    """The file of ``frame`` in the image sequence ``path`` (its last digit group, zero-padded)."""
    head, tail = os.path.split(path)
    m = _SEQ_DIGITS.search(tail)
    if not m:
        raise SkyError(f"{path}: an image sequence needs a frame number in its file name")
    digits = m.group(1)
    number = str(max(0, int(frame))).zfill(len(digits))
    return os.path.join(head, tail[:m.start(1)] + number + tail[m.end(1):])


# ------------------------------------------------------------------------------------------------
# The world

def _linked_from(socket):
    if not socket.is_linked:
        return None
    link = socket.links[0]
    if getattr(link, "is_muted", False) or not getattr(link, "is_valid", True):
        return None
    return link.from_node, link.from_socket


def _active_world_output(tree):
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    for n in outputs:
        if n.is_active_output and n.target in ("ALL", "CYCLES"):
            return n
    return outputs[0] if outputs else None


def mapping_transform(node) -> Tuple[np.ndarray, np.ndarray]:
    """(3×3 matrix, translation) of a Mapping node acting on a direction, as Cycles applies it."""
    from mathutils import Euler

    vt = node.vector_type
    loc = np.array(node.inputs["Location"].default_value, dtype=np.float64) if "Location" in node.inputs else np.zeros(3)
    rot = tuple(node.inputs["Rotation"].default_value)
    scale = np.array(node.inputs["Scale"].default_value, dtype=np.float64)
    R = np.array(Euler(rot, "XYZ").to_matrix(), dtype=np.float64)
    if vt == "POINT":
        return R @ np.diag(scale), loc
    if vt == "VECTOR":
        return R @ np.diag(scale), np.zeros(3)
    if vt == "NORMAL":
        with np.errstate(divide="ignore"):
            inv = np.where(scale != 0.0, 1.0 / scale, 0.0)
        return R @ np.diag(inv), np.zeros(3)
    # TEXTURE: the inverse transform, inverse(R) (v - loc) / scale
    with np.errstate(divide="ignore"):
        inv = np.where(scale != 0.0, 1.0 / scale, 0.0)
    M = np.diag(inv) @ R.T
    return M, -(M @ loc)


class WorldPlan:
    """How a world's background is evaluated: 'constant', 'environment' or 'panorama'."""

    def __init__(self, kind: str, **fields):
        self.kind = kind
        self.__dict__.update(fields)


def plan_world(world) -> WorldPlan:
    """Inspects a world's nodes: which evaluation reproduces what Cycles sees behind the window."""
    if world is None:
        raise SkyError("the scene has no World: add one, or choose an image as the sky")
    tree = world.node_tree
    if tree is None:
        return WorldPlan("constant", color=np.array(world.color[:3], dtype=np.float32), strength=1.0)
    out = _active_world_output(tree)
    if out is None:
        raise SkyError(f"World '{world.name}' has no World Output node")
    src = _linked_from(out.inputs["Surface"])
    if src is None:
        return WorldPlan("constant", color=np.zeros(3, np.float32), strength=0.0)
    node, _ = src
    if node.bl_idname != "ShaderNodeBackground" or node.mute:
        return WorldPlan("panorama")
    if node.inputs["Strength"].is_linked:
        return WorldPlan("panorama")
    strength = float(node.inputs["Strength"].default_value)
    col = _linked_from(node.inputs["Color"])
    if col is None:
        return WorldPlan("constant", color=np.array(node.inputs["Color"].default_value[:3], np.float32),
                         strength=strength)
    env, sock = col
    if env.bl_idname != "ShaderNodeTexEnvironment" or env.mute or sock.name != "Color":
        return WorldPlan("panorama")
    image = env.image
    if image is None:
        # Cycles shows magenta for a texture without an image.
        return WorldPlan("constant", color=np.array([1.0, 0.0, 1.0], np.float32), strength=strength)
    if image.source not in ("FILE", "GENERATED") or env.projection not in ("EQUIRECTANGULAR", "MIRROR_BALL"):
        return WorldPlan("panorama")
    transform, translation = None, None
    vec = _linked_from(env.inputs["Vector"])
    if vec is not None:
        mapping, _ = vec
        if mapping.bl_idname != "ShaderNodeMapping" or mapping.mute:
            return WorldPlan("panorama")
        if any(s.is_linked for s in mapping.inputs if s.name != "Vector"):
            return WorldPlan("panorama")
        coord = _linked_from(mapping.inputs["Vector"])
        if coord is not None:
            tc, tc_sock = coord
            if tc.bl_idname != "ShaderNodeTexCoord" or tc_sock.name != "Generated":
                return WorldPlan("panorama")
        transform, translation = mapping_transform(mapping)
    return WorldPlan("environment", image=image, projection=env.projection, strength=strength,
                     transform=transform, translation=translation)


def _fingerprint_struct(struct, h, depth: int = 0) -> None:
    """Feeds the values of an RNA struct's simple properties (and small nested structs) to h."""
    import bpy

    for prop in struct.bl_rna.properties:
        ident = prop.identifier
        if ident in _SKIP_PROPS:
            continue
        try:
            value = getattr(struct, ident)
        except Exception:
            continue
        if prop.type == "POINTER":
            if value is None:
                h.update(f"{ident}=None;".encode())
            elif isinstance(value, bpy.types.ID):
                h.update(f"{ident}=ID:{value.name}:{getattr(value, 'filepath', '')};".encode())
                if isinstance(value, bpy.types.Image):
                    h.update(f"{value.source}:{value.is_dirty}:{tuple(value.size)}".encode())
            elif depth < 2:
                _fingerprint_struct(value, h, depth + 1)
        elif prop.type == "COLLECTION":
            continue
        else:
            try:
                if getattr(prop, "is_array", False) or (hasattr(value, "__len__") and not isinstance(value, str)):
                    value = tuple(value)
            except TypeError:
                pass
            h.update(f"{ident}={value!r};".encode())


_SKIP_PROPS = {
    "rna_type", "location", "location_absolute", "width", "height", "dimensions", "select", "show_options",
    "show_preview", "show_texture", "hide", "color", "use_custom_color", "label", "parent", "bl_icon",
    "bl_description", "bl_width_default", "bl_width_min", "bl_width_max", "bl_height_default",
    "bl_height_min", "bl_height_max", "color_tag", "warning_propagation", "is_active_output",
    "hide_value", "show_expanded", "enabled", "link_limit", "is_multi_input", "is_output",
    "display_shape", "description", "is_icon_visible", "inferred_structure_type", "is_inactive",
    "pin_gizmo", "is_unavailable",
}


def world_fingerprint(world) -> str:
    """A hash of everything in an (evaluated) world that changes what its background looks like."""
    h = hashlib.sha1()
    h.update(f"world:{world.name}:{tuple(world.color)}".encode())
    trees, seen = [world.node_tree] if world.node_tree else [], set()
    while trees:
        tree = trees.pop()
        if tree is None or tree.name_full in seen and tree is not world.node_tree:
            continue
        seen.add(tree.name_full)
        for node in sorted(tree.nodes, key=lambda n: n.name):
            h.update(f"node:{node.bl_idname}:{node.name}:{node.mute};".encode())
            _fingerprint_struct(node, h)
            for sock in node.inputs:
                h.update(f"in:{sock.identifier}:{sock.is_linked};".encode())
                if hasattr(sock, "default_value"):
                    v = sock.default_value
                    try:
                        v = tuple(v)
                    except TypeError:
                        pass
                    h.update(repr(v).encode())
            group = getattr(node, "node_tree", None)
            if group is not None:
                trees.append(group)
        for link in tree.links:
            h.update(f"link:{link.from_node.name}.{link.from_socket.identifier}->"
                     f"{link.to_node.name}.{link.to_socket.identifier}:{getattr(link, 'is_muted', False)};".encode())
    return h.hexdigest()


def _has_animation(idblock) -> bool:
    ad = getattr(idblock, "animation_data", None)
    return ad is not None and (ad.action is not None or len(ad.drivers) > 0 or len(ad.nla_tracks) > 0)


def is_animated(world) -> bool:
    """True if the world or its node trees (groups included) carry keyframes, NLA or drivers."""
    if _has_animation(world):
        return True
    trees, seen = [world.node_tree], set()
    while trees:
        tree = trees.pop()
        if tree is None or tree.name_full in seen:
            continue
        seen.add(tree.name_full)
        if _has_animation(tree):
            return True
        trees += [n.node_tree for n in tree.nodes if getattr(n, "node_tree", None) is not None]
    return False


# ------------------------------------------------------------------------------------------------
# Panorama of a procedural world, rendered with Cycles

PANO_SCENE = ".vitrail_panorama"  # vitrail.blender_sky.PANORAMA_SCENE


def panorama_width(light_size, fov: float, samples: int) -> int:
    """Width of the equirectangular panorama: a power of two in [64, 1024] whose pixels are about
    half a light pixel (its samples then interpolate it; measured against Cycles' own view of a
    Sky Texture: 7 % mean error with pixels of a whole light pixel, 1.3 % with half)."""
    want = 2.0 * TAU / pixel_angle(light_size, fov)
    width = 64
    while width < want and width < 1024:
        width *= 2
    return width


def render_panorama(world, frame: int, width: int, render_samples: int = 16) -> np.ndarray:
    """``world`` as an equirectangular panorama (width × width/2, row 0 at the top) rendered with
    Cycles at ``frame`` by the library's one panorama renderer
    (``vitrail.blender_sky.render_world_panorama``, in a temporary scene removed afterwards)."""
    from vitrail import blender_sky

    try:
        return blender_sky.render_world_panorama(world, width, samples=render_samples, frame=frame)
    except RuntimeError as exc:
        raise SkyError(str(exc)) from None
