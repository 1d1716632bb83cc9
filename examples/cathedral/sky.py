"""The sky behind a window: the HDRIs that ship inside the bpy wheel, and the light plane a
window sees of them (Blender's own equirectangular convention, so that what we relight with is
what Blender's World shows).

A window with outward normal ``n`` (pointing from the nave to the outside) and up vector ``up``
sees, on its light plane, the directions ``n + tan(fov/2) (s r + t (H/W) up)``, ``s, t`` in
[-1, 1], ``r = n x up`` being the right of a visitor who looks out through the glass: the
library's light-plane model (``vitrail.simulate.sample_light_plane``), the one the Blender node
and the simulations use. Row 0 of the light plane is the top, column 0 the visitor's left. Each
light cell averages ``supersample``² directions: the sun covers a fraction of a cell.
"""
from __future__ import annotations

import glob
import importlib.util
import os

import numpy as np

HDRI_NAMES = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")


def hdri_dir() -> str:
    """bpy's ``datafiles/studiolights/world`` folder, found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("bpy is not installed: the demo needs the bpy wheel (Blender as a Python module)")
    root = list(spec.submodule_search_locations)[0]
    hits = sorted(glob.glob(os.path.join(root, "[0-9]*.[0-9]*", "datafiles", "studiolights", "world")))
    if not hits:
        raise RuntimeError(f"no studiolights/world folder under {root}: is this a complete bpy wheel?")
    return hits[-1]


def hdri_path(name: str) -> str:
    """Path of a named HDRI of the bpy wheel ({city, courtyard, ..., sunset}) or of any .exr file."""
    if os.path.isfile(name):
        return os.path.abspath(name)
    if name not in HDRI_NAMES:
        raise ValueError(f"hdri: {name!r} is neither a file nor one of bpy's HDRIs {HDRI_NAMES}")
    return os.path.join(hdri_dir(), name + ".exr")


def load_hdri(name: str) -> np.ndarray:
    """An HDRI as float32 ``(H, W, 3)``, scene-linear, row 0 the zenith side (top)."""
    path = hdri_path(name)
    import bpy  # Blender reads its own EXRs; the image is removed again at once

    img = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = img.size
        if w == 0 or h == 0:
            raise RuntimeError(f"{path}: Blender could not read this image")
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    rgb = np.ascontiguousarray(px.reshape(h, w, 4)[::-1, :, :3])  # Blender's rows start at the bottom
    # Half-float HDRIs hold tiny negative values from filtering; radiance is >= 0 (as the library's
    # own reader clamps them).
    return np.maximum(rgb, 0.0, out=rgb)


def window_sky(env: np.ndarray, normal, *, up=(0.0, 0.0, 1.0), size=(32, 32), fov_deg=90.0,
               rotation_z: float = 0.0, strength: float = 1.0, supersample: int = 4) -> np.ndarray:
    """The light plane behind a window: float32 ``(H_l, W_l, 3)``, ``supersample``² directions
    averaged per cell, by the library's one light-plane model (``vitrail.simulate.
    sample_light_plane``, which the Blender node uses too).

    ``rotation_z`` (radians) is the World's Mapping rotation: Blender looks the map up at
    ``R_z(rotation) d`` for a world direction ``d``.
    """
    import vitrail.simulate as sim

    c, s = np.cos(rotation_z), np.sin(rotation_z)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rgb = sim.sample_light_plane(env, size, normal=normal, up=up, fov=fov_deg, samples=supersample, transform=rz)
    return np.ascontiguousarray(rgb * np.float32(strength), dtype=np.float32)
