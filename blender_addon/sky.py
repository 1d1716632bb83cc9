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
to about that footprint (so a 1024-wide HDRI does not alias into a 16² plane).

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
import tempfile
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


def light_plane_directions(matrix_world, light_size: Tuple[int, int], fov: float,
                           samples: int = 1) -> np.ndarray:
    """World directions (H_l, W_l, samples², 3) of the light plane's pixels (see the module doc)."""
    w_l, h_l = int(light_size[0]), int(light_size[1])
    if w_l < 1 or h_l < 1:
        raise SkyError(f"light plane size must be positive, got {w_l}x{h_l}")
    if not 0.0 < fov < math.pi:
        raise SkyError(f"field of view must lie in (0, 180) degrees, got {math.degrees(fov):.3g}")
    s = max(1, int(samples))
    axes = window_axes(matrix_world)
    offsets = (np.arange(s) + 0.5) / s
    cols = (np.arange(w_l)[:, None] + offsets[None, :]).reshape(-1)  # (W_l*s)
    rows = (np.arange(h_l)[:, None] + offsets[None, :]).reshape(-1)  # (H_l*s)
    tx = math.tan(0.5 * fov)
    ty = tx * h_l / w_l
    a = (2.0 * cols / w_l - 1.0) * tx
    b = (1.0 - 2.0 * rows / h_l) * ty
    a = a.reshape(w_l, s)
    b = b.reshape(h_l, s)
    # (H_l, s_y, W_l, s_x)
    A = np.broadcast_to(a[None, None, :, :], (h_l, s, w_l, s))
    B = np.broadcast_to(b[:, :, None, None], (h_l, s, w_l, s))
    d = A[..., None] * axes[0] + B[..., None] * axes[1] - axes[2]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d = d.transpose(0, 2, 1, 3, 4).reshape(h_l, w_l, s * s, 3)
    return d


def pixel_angle(light_size: Tuple[int, int], fov: float) -> float:
    """Angular size (radians) of a light pixel at the plane's centre."""
    return fov / max(1, int(light_size[0]))


# ------------------------------------------------------------------------------------------------
# Environment maps (arrays with row 0 at the top, like the library's images)

def equirect_uv(d: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Cycles' equirectangular lookup of directions d (..., 3): texture (u, v), v = 0 at the bottom."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    u = 0.5 - np.arctan2(y, x) / TAU
    v = 0.5 + np.arctan2(z, np.hypot(x, y)) / math.pi
    return u, v


def mirror_ball_uv(d: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Cycles' mirror-ball lookup (direction_to_mirrorball) of directions d (..., 3)."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    x, y, z = d[..., 0], d[..., 1] - 1.0, d[..., 2]
    div = 2.0 * np.sqrt(np.maximum(-0.5 * y, 0.0))
    div = np.where(div > 0.0, div, 1.0)
    return 0.5 * (x / div + 1.0), 0.5 * (z / div + 1.0)


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray, wrap_u: bool = True) -> np.ndarray:
    """Bilinear lookup of ``image`` (H, W, C), row 0 at the top, at texture coordinates (u, v)
    (v = 0 at the bottom, pixel centres at (i + ½)/W as in Blender); u wraps, v clamps."""
    h, w = image.shape[:2]
    fx = u * w - 0.5
    fy = (1.0 - v) * h - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    tx = (fx - x0)[..., None]
    ty = (fy - y0)[..., None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    x1 = x0 + 1
    y1 = np.clip(y0 + 1, 0, h - 1)
    y0 = np.clip(y0, 0, h - 1)
    if wrap_u:
        x0 %= w
        x1 %= w
    else:
        x0 = np.clip(x0, 0, w - 1)
        x1 = np.clip(x1, 0, w - 1)
    top = image[y0, x0] * (1.0 - tx) + image[y0, x1] * tx
    bottom = image[y1, x0] * (1.0 - tx) + image[y1, x1] * tx
    return top * (1.0 - ty) + bottom * ty


def prefilter(image: np.ndarray, footprint: float, samples: int) -> np.ndarray:
    """Box-halves an equirectangular ``image`` while its pixels stay smaller than a sample's share
    of a light pixel (``footprint`` radians / ``samples``): a mip level chosen for the lookup."""
    target = footprint / max(1, samples)
    img = np.asarray(image, dtype=np.float32)
    while img.shape[1] >= 8 and img.shape[0] >= 4 and 2.0 * (TAU / img.shape[1]) <= target:
        h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
        img = img[:h, :w]
        img = 0.25 * (img[0::2, 0::2] + img[1::2, 0::2] + img[0::2, 1::2] + img[1::2, 1::2])
    return np.ascontiguousarray(img, dtype=np.float32)


def sample_environment(env: np.ndarray, directions: np.ndarray, projection: str = "EQUIRECTANGULAR",
                       transform: Optional[np.ndarray] = None, translation: Optional[np.ndarray] = None
                       ) -> np.ndarray:
    """The mean of ``env`` over each pixel's directions (H_l, W_l, S, 3) → (H_l, W_l, 3).

    ``transform`` (3, 3) and ``translation`` (3,) map a world direction to the lookup vector (the
    world's Mapping node); the vector is normalised by the lookup, as in Cycles.
    """
    d = directions
    if transform is not None:
        d = d @ np.asarray(transform, dtype=np.float64).T
    if translation is not None:
        d = d + np.asarray(translation, dtype=np.float64)
    if projection == "MIRROR_BALL":
        u, v = mirror_ball_uv(d)
        values = bilinear(env, u, v, wrap_u=False)
    else:
        u, v = equirect_uv(d)
        values = bilinear(env, u, v, wrap_u=True)
    return np.ascontiguousarray(values[..., :3].mean(axis=2), dtype=np.float32)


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
    return rgb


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

PANO_SCENE = ".vitrail_panorama"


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
    """Renders ``world`` as an equirectangular panorama (width × width/2) with Cycles on the CPU at
    ``frame``, in a temporary scene that is removed afterwards; returns (H, W, 3), row 0 at the top,
    laid out like an Environment Texture without mapping (the camera is turned so that it is)."""
    import bpy

    height = max(1, width // 2)
    scene = bpy.data.scenes.new(PANO_SCENE)
    cam_data = obj = None
    fd, path = tempfile.mkstemp(prefix="vitrail_pano_", suffix=".exr")
    os.close(fd)
    loaded = None
    try:
        scene.world = world
        scene.render.engine = "CYCLES"
        cy = scene.cycles
        cy.device = "CPU"
        cy.samples = max(1, int(render_samples))
        cy.use_denoising = False
        cy.use_adaptive_sampling = False
        cy.pixel_filter_type = "BOX"
        cy.filter_width = 1.0
        cy.seed = 0
        scene.render.resolution_x = width
        scene.render.resolution_y = height
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        scene.render.image_settings.exr_codec = "ZIP"
        cam_data = bpy.data.cameras.new(PANO_SCENE)
        cam_data.type = "PANO"
        cam_data.panorama_type = "EQUIRECTANGULAR"
        obj = bpy.data.objects.new(PANO_SCENE, cam_data)
        # Turned so that the panorama's pixel (u, v) looks where an Environment Texture's does.
        obj.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)
        scene.collection.objects.link(obj)
        scene.camera = obj
        scene.frame_set(int(frame))
        result = bpy.ops.render.render(write_still=False, scene=scene.name)
        if "FINISHED" not in result:
            raise SkyError(f"Cycles could not render the panorama of World '{world.name}' ({result})")
        bpy.data.images["Render Result"].save_render(path, scene=scene)
        loaded = bpy.data.images.load(path, check_existing=False)
        buf = np.empty(width * height * loaded.channels, dtype=np.float32)
        loaded.pixels.foreach_get(buf)
        arr = buf.reshape(height, width, loaded.channels)[::-1, :, :3]
        return np.ascontiguousarray(np.nan_to_num(arr, nan=0.0, posinf=0.0, neginf=0.0), dtype=np.float32)
    finally:
        if loaded is not None:
            bpy.data.images.remove(loaded)
        if obj is not None:
            bpy.data.objects.remove(obj)
        if cam_data is not None:
            bpy.data.cameras.remove(cam_data)
        bpy.data.scenes.remove(scene)
        try:
            os.remove(path)
        except OSError:
            pass
