"""The sky behind a window: the HDRIs that ship inside the bpy wheel, and the light plane a
window sees of them (Blender's own equirectangular convention, so that what we relight with is
what Blender's World shows).

A window with outward normal ``n`` (pointing from the nave to the outside) and up vector ``up``
sees, on its light plane, the directions ``n + tan(fov/2) (s r + t up)``, ``s, t`` in [-1, 1],
``r = n x up`` being the right of a visitor who looks out through the glass. Row 0 of the
light plane is the top (``t = 1``), column 0 the visitor's left, as the library's conventions
ask. Each light cell averages ``supersample``² directions: the sun covers a fraction of a cell.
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
    return np.ascontiguousarray(px.reshape(h, w, 4)[::-1, :, :3])  # Blender's rows start at the bottom


def rotate_z(d: np.ndarray, angle: float) -> np.ndarray:
    """Rotates direction vectors ``(..., 3)`` about +Z by ``angle`` radians (a Mapping node's POINT rotation)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def equirect_lookup(env: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an equirectangular map at world directions ``(..., 3)``.

    Blender's convention: ``u = 0.5 - atan2(y, x) / 2pi`` (the map's centre faces +X),
    ``v = 0.5 + atan2(z, hypot(x, y)) / pi`` (v = 1 at the zenith, the top row here).
    """
    H, W, _ = env.shape
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = 0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2 * np.pi)
    v = 0.5 + np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1])) / np.pi
    fx = (u % 1.0) * W - 0.5
    fy = (1.0 - v) * H - 0.5
    x0 = np.floor(fx).astype(np.int64)
    y0 = np.floor(fy).astype(np.int64)
    ax = (fx - x0)[..., None]
    ay = (fy - y0)[..., None]
    xa, xb = x0 % W, (x0 + 1) % W            # longitude wraps
    ya, yb = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    top = env[ya, xa] * (1 - ax) + env[ya, xb] * ax
    bot = env[yb, xa] * (1 - ax) + env[yb, xb] * ax
    return top * (1 - ay) + bot * ay


def window_directions(normal, up=(0.0, 0.0, 1.0), size=(32, 32), fov_deg=90.0, supersample=1) -> np.ndarray:
    """World directions of a window's light-plane cells, ``(H_l*s, W_l*s, 3)`` (s = supersample)."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    u = np.asarray(up, np.float64)
    u = u - n * (u @ n)
    if np.linalg.norm(u) < 1e-9:
        raise ValueError(f"window_directions: up {up} is parallel to the normal {normal}")
    u /= np.linalg.norm(u)
    r = np.cross(n, u)
    W, H = int(size[0]), int(size[1])
    k = np.tan(np.deg2rad(fov_deg) / 2)
    s = (np.arange(W * supersample) + 0.5) / (W * supersample) * 2 - 1
    t = 1 - (np.arange(H * supersample) + 0.5) / (H * supersample) * 2   # row 0 = top
    ss, tt = np.meshgrid(s, t)
    return n + k * (ss[..., None] * r * (W / max(W, H)) + tt[..., None] * u * (H / max(W, H)))


def window_sky(env: np.ndarray, normal, *, up=(0.0, 0.0, 1.0), size=(32, 32), fov_deg=90.0,
               rotation_z: float = 0.0, strength: float = 1.0, supersample: int = 4) -> np.ndarray:
    """The light plane behind a window: float32 ``(H_l, W_l, 3)``, box-filtered over each cell.

    ``rotation_z`` (radians) is the World's Mapping rotation: Blender looks the map up at
    ``R_z(rotation) d`` for a world direction ``d``.
    """
    d = window_directions(normal, up, size, fov_deg, supersample)
    rgb = equirect_lookup(env, rotate_z(d, rotation_z)) * strength
    W, H = int(size[0]), int(size[1])
    rgb = rgb.reshape(H, supersample, W, supersample, 3).mean(axis=(1, 3))
    return np.ascontiguousarray(rgb, dtype=np.float32)
