"""Level of detail: which level of an LTM's pyramid a Vitrail Window relights.

The library's pyramid (``vitrail.lod_pyramid``) pools the LTM 2 × 2 on the camera and light sides
per level, so level k is a window of camera size / 2^k relit from the light plane pooled to its
light size. Like a mipmap, the level follows the window's *footprint*: screen pixels per LTM
camera pixel at the render resolution (``vitrail.choose_level``: level ⌊log2(1 / f) + bias⌋,
clamped to the pyramid).

The footprint is measured by projecting the window object's bounding rectangle — its local XY
extent, the rectangle the LTM's UV square covers — through the scene's active camera
(``bpy_extras.object_utils.world_to_camera_view``, which follows the lens, sensor fit, shift and
orthographic scale) to pixels at the render resolution (× its percentage). Along the window's
local X the on-screen length is the longer of the rectangle's two X edges (perspective makes the
nearer one longer: no part of the window is drawn coarser than it is seen), divided by the LTM
camera width; likewise along Y with the height. The footprint is the smaller of the two, as a
mipmap takes the larger texel-per-pixel derivative: a window seen obliquely becomes coarser.

No camera, a non-camera object as the scene camera, a panoramic camera, or a window reaching
behind the camera's plane: the footprint is unknown and level 0 is used (with a note).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional, Tuple

import numpy as np

#: Footprints below this (a window seen exactly edge-on) are clamped to it: the coarsest level.
MIN_FOOTPRINT = 1e-9


class LodChoice(NamedTuple):
    level: int                   # the pyramid level relit
    levels: int                  # levels in the pyramid
    footprint: Optional[float]   # screen pixels per level-0 LTM camera pixel (None: not measured)
    how: str                     # a line for the node's status


def render_size(scene) -> Tuple[int, int]:
    """The render's pixel size (resolution × percentage), as Cycles renders it."""
    r = scene.render
    pct = r.resolution_percentage / 100.0
    return max(1, int(r.resolution_x * pct)), max(1, int(r.resolution_y * pct))


def window_rectangle(obj_eval) -> np.ndarray:
    """The window's bounding rectangle in world space, (4, 3): corners (x0, y0), (x1, y0),
    (x1, y1), (x0, y1) of the evaluated object's local XY extent, at its bounding box's mid-Z."""
    box = np.array([tuple(c) for c in obj_eval.bound_box], np.float64)
    (x0, y0, z0), (x1, y1, z1) = box.min(axis=0), box.max(axis=0)
    z = 0.5 * (z0 + z1)
    local = np.array([[x0, y0, z, 1], [x1, y0, z, 1], [x1, y1, z, 1], [x0, y1, z, 1]], np.float64)
    world = local @ np.array(obj_eval.matrix_world, np.float64).T
    return world[:, :3] / world[:, 3:]


def window_footprint(scene, depsgraph, obj_eval, camera_size) -> Tuple[Optional[float], str]:
    """(footprint, note): screen pixels per LTM camera pixel of ``obj_eval`` (an evaluated window
    object) through the scene's camera at the render resolution, the smaller over the window's
    two axes; None and why when it cannot be measured (see the module comment)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    cam = scene.camera
    if cam is None:
        return None, "no scene camera"
    if cam.type != "CAMERA":
        return None, f"the scene camera '{cam.name}' is not a camera"
    cam_eval = cam.evaluated_get(depsgraph) if depsgraph is not None else cam
    if cam_eval.data.type == "PANO":
        return None, f"camera '{cam.name}' is panoramic"
    if obj_eval is None:
        return None, "no window object"
    width, height = render_size(scene)
    corners = []
    for p in window_rectangle(obj_eval):
        ndc = world_to_camera_view(scene, cam_eval, Vector(p))
        if cam_eval.data.type != "ORTHO" and ndc.z <= 0.0:
            return None, f"the window reaches behind camera '{cam.name}'"
        corners.append((ndc.x * width, ndc.y * height))
    c = np.array(corners, np.float64)
    edge = lambda a, b: float(np.hypot(*(c[b] - c[a])))  # noqa: E731
    along_x = max(edge(0, 1), edge(3, 2))
    along_y = max(edge(0, 3), edge(1, 2))
    w_c, h_c = camera_size
    f = min(along_x / w_c, along_y / h_c)
    if not math.isfinite(f):
        return None, "the window's projection is not finite"
    return max(f, MIN_FOOTPRINT), ""


def choose(node, scene, depsgraph, obj_eval, pyramid) -> LodChoice:
    """The level a node relights: its manual level, or the footprint's (automatic mode). The
    footprint is measured in both modes, so the UI shows it beside a manual level too."""
    import vitrail

    levels = len(pyramid)
    size = lambda k: "x".join(map(str, pyramid.level(k).geometry.camera_size))  # noqa: E731
    footprint, note = window_footprint(scene, depsgraph, obj_eval, pyramid.level(0).geometry.camera_size)
    measured = note if footprint is None else f"footprint {footprint:.3g} px/px"
    if node.lod_mode == "MANUAL":
        asked = int(node.level_of_detail)
        level = min(asked, levels - 1)
        clamp = f" (asked {asked}; the pyramid has {levels})" if level != asked else ""
        return LodChoice(level, levels, footprint, f"LOD: level {level} of {levels} ({size(level)}), manual{clamp}; "
                                                   f"{measured}")
    level = 0 if footprint is None else vitrail.choose_level(footprint, levels, bias=float(node.lod_bias))
    return LodChoice(level, levels, footprint, f"LOD: level {level} of {levels} ({size(level)}), automatic: {measured}")
