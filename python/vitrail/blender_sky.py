"""Blender's sky model as equirectangular panoramas: the World's Sky Texture rendered with Cycles.

Each panorama is the sky for one sun position, rendered headless through bpy by
:func:`render_world_panorama` (Cycles on the CPU, a panoramic equirectangular camera whose
mapping is Blender's — the one ``vitrail/simulate/sky.h`` uses; the Blender add-on renders
procedural worlds with the same function), then read back as float32 ``(H, W, 3)``, row 0 at the top.
Renders are cached on disk, keyed by every parameter and Blender's version, in ``cache_dir``
(default ``$VITRAIL_CACHE`` or ``~/.cache/vitrail``) ``/sky``: a time-lapse renders each distinct
sun once; sun positions are rounded to 0.1° (well inside the solar disc's 0.27° radius) so a
time-lapse's nearby frames share a render.

bpy is imported only inside this module, and only when a render is needed.

Sky types (Blender 5.0): "MULTIPLE_SCATTERING" (default; the physical model with air, aerosol
and ozone densities — ``turbidity`` / 3 sets the aerosol density), "SINGLE_SCATTERING",
"PREETHAM" and "HOSEK_WILKIE" (``turbidity`` passed as is).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from typing import Optional, Sequence

import numpy as _np

SKY_TYPES = ("MULTIPLE_SCATTERING", "SINGLE_SCATTERING", "PREETHAM", "HOSEK_WILKIE")
#: Bumped whenever the rendering set-up changes, so stale cache entries are never reused.
_RENDER_VERSION = 3


def cache_folder(cache_dir: Optional[str] = None) -> str:
    base = cache_dir or os.environ.get("VITRAIL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "vitrail")
    return os.path.join(os.fspath(base), "sky")


def _blender_version() -> str:
    # The version is read from the installed wheel's metadata: no bpy import needed for a cache hit.
    try:
        from importlib.metadata import version

        return version("bpy")
    except Exception:  # pragma: no cover - bpy not installed: rendering will say so
        return "unknown"


def sun_rotation(azimuth: float) -> float:
    """Blender's ``sun_rotation`` (radians) for an azimuth in degrees from north (+Y) toward east
    (+X). Measured through this module's panorama camera: the sun's glow peaks at the azimuth
    equal to ``sun_rotation`` read as a compass bearing (rotation 0 → north, 250° → 249°)."""
    return math.radians(azimuth) % (2 * math.pi)


def _key(params: dict) -> str:
    return hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:20]


def render_sky(sun_elevation: float, sun_azimuth: float, *, sky_type: str = "MULTIPLE_SCATTERING",
               size: Sequence[int] = (256, 128), samples: int = 16, turbidity: float = 3.0, strength: float = 1.0,
               sun_disc: bool = True, cache_dir: Optional[str] = None) -> _np.ndarray:
    """Blender's Sky Texture for one sun position as an equirectangular map ``(H, W, 3)``.

    Parameters
    ----------
    sun_elevation, sun_azimuth : float
        Degrees; azimuth from north toward east (world axes +X east, +Y north, +Z up).
    sky_type : str
        One of :data:`SKY_TYPES`.
    size : (W, H)
        Panorama size (W = 2 H is the usual equirectangular aspect).
    samples : int
        Cycles samples per pixel (the sky is smooth; the sun's disc needs a few).
    turbidity : float
        Haze: HOSEK_WILKIE / PREETHAM's turbidity, or aerosol density = turbidity / 3 for the
        scattering models.
    strength : float
        The Background shader's strength.
    sun_disc : bool
        Include the solar disc.
    cache_dir : str, optional
    """
    if sky_type not in SKY_TYPES:
        raise ValueError(f"render_sky: sky_type must be one of {list(SKY_TYPES)}, got {sky_type!r}")
    w, h = (int(v) for v in size)
    if w < 4 or h < 2:
        raise ValueError(f"render_sky: size must be at least (4, 2), got {tuple(size)}")
    if not (math.isfinite(sun_elevation) and math.isfinite(sun_azimuth)):
        raise ValueError("render_sky: sun elevation and azimuth must be finite")
    if int(samples) < 1:
        raise ValueError(f"render_sky: samples must be >= 1, got {samples}")
    params = dict(v=_RENDER_VERSION, blender=_blender_version(), sky_type=sky_type, size=[w, h],
                  samples=int(samples), elevation=round(float(sun_elevation), 1),
                  azimuth=round(float(sun_azimuth) % 360.0, 1), turbidity=round(float(turbidity), 2),
                  strength=float(strength), sun_disc=bool(sun_disc))
    folder = cache_folder(cache_dir)
    path = os.path.join(folder, f"sky-{_key(params)}.npy")
    if os.path.isfile(path):
        try:
            arr = _np.load(path)
            if arr.shape == (h, w, 3) and arr.dtype == _np.float32:
                return arr
        except (OSError, ValueError):
            pass  # a damaged entry: render again
    arr = _render(params)
    os.makedirs(folder, exist_ok=True)
    tmp = path + f".{os.getpid()}.tmp.npy"
    _np.save(tmp, arr)
    os.replace(tmp, path)  # atomic: concurrent renders of one key cannot leave a torn file
    return arr


#: Name of the temporary scene a panorama is rendered in (removed afterwards).
PANORAMA_SCENE = ".vitrail_panorama"


def _import_bpy(what: str):
    try:
        import bpy  # noqa: PLC0415 (only here: bpy is heavy and optional)
    except ImportError as e:  # pragma: no cover
        raise RuntimeError(f"{what}: Blender's renderer needs the bpy package (pip install bpy==5.0.1)") from e
    return bpy


def render_world_panorama(world, width: int, *, height: Optional[int] = None, samples: int = 16,
                          frame: Optional[int] = None) -> _np.ndarray:
    """Renders a Blender World as an equirectangular panorama ``(H, W, 3)``, row 0 at the top,
    laid out like an Environment Texture without mapping (Blender's mapping, as
    ``vitrail/simulate/sky.h`` uses): Cycles on the CPU, a box pixel filter, fixed seed, no
    adaptive sampling or denoising, so a render is a deterministic function of the world.

    It renders in a temporary scene that is removed afterwards, so it is safe inside a running
    Blender (the open file is left as it was): the Blender add-on renders procedural worlds with it
    and :func:`render_sky` the Sky Texture. ``frame``: the frame to evaluate an animated world at.
    Non-finite pixels (a solar disc can overflow float32) become 10x the brightest finite value.
    """
    bpy = _import_bpy("render_world_panorama")
    width = int(width)
    height = max(1, width // 2) if height is None else int(height)
    if width < 4 or height < 2:
        raise ValueError(f"render_world_panorama: size must be at least 4x2, got {width}x{height}")
    scene = bpy.data.scenes.new(PANORAMA_SCENE)
    cam_data = obj = loaded = None
    fd, path = tempfile.mkstemp(prefix="vitrail_pano_", suffix=".exr")
    os.close(fd)
    try:
        scene.world = world
        scene.render.engine = "CYCLES"
        cy = scene.cycles
        cy.device = "CPU"
        cy.samples = max(1, int(samples))
        cy.use_denoising = False
        cy.use_adaptive_sampling = False
        cy.pixel_filter_type = "BOX"
        cy.filter_width = 1.0
        cy.seed = 0
        scene.render.resolution_x, scene.render.resolution_y = width, height
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        scene.render.image_settings.exr_codec = "ZIP"
        cam_data = bpy.data.cameras.new(PANORAMA_SCENE)
        cam_data.type = "PANO"
        cam_data.panorama_type = "EQUIRECTANGULAR"
        obj = bpy.data.objects.new(PANORAMA_SCENE, cam_data)
        # Looking along +X with +Z up: pixel (u, v) then looks where an Environment Texture's does
        # (checked against an Environment Texture round trip in the tests).
        obj.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)
        scene.collection.objects.link(obj)
        scene.camera = obj
        if frame is not None:
            scene.frame_set(int(frame))
        result = bpy.ops.render.render(write_still=False, scene=scene.name)
        if "FINISHED" not in result:
            raise RuntimeError(f"Cycles could not render the panorama of World '{world.name}' ({result})")
        bpy.data.images["Render Result"].save_render(path, scene=scene)
        loaded = bpy.data.images.load(path, check_existing=False)
        buf = _np.empty(width * height * loaded.channels, dtype=_np.float32)
        loaded.pixels.foreach_get(buf)
        arr = _np.ascontiguousarray(buf.reshape(height, width, loaded.channels)[::-1, :, :3])  # rows from the top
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
    finite = _np.isfinite(arr)
    if not finite.all():
        top = float(arr[finite].max()) if finite.any() else 0.0
        arr = _np.where(_np.isnan(arr), 0.0, _np.where(_np.isinf(arr), 10.0 * top, arr)).astype(_np.float32)
    return _np.maximum(arr, 0.0)


def _render(params: dict) -> _np.ndarray:
    bpy = _import_bpy("render_sky")
    w, h = params["size"]
    world = bpy.data.worlds.new(".vitrail_sky")
    try:
        world.use_nodes = True
        nodes, links = world.node_tree.nodes, world.node_tree.links
        nodes.clear()
        sky = nodes.new("ShaderNodeTexSky")
        sky.sky_type = params["sky_type"]
        sky.sun_elevation = math.radians(params["elevation"])
        sky.sun_rotation = sun_rotation(params["azimuth"])
        if hasattr(sky, "sun_disc"):
            sky.sun_disc = params["sun_disc"]
        if params["sky_type"] in ("HOSEK_WILKIE", "PREETHAM"):
            sky.turbidity = max(1.0, min(10.0, params["turbidity"]))
        elif hasattr(sky, "aerosol_density"):
            sky.aerosol_density = max(0.0, min(10.0, params["turbidity"] / 3.0))
        bg = nodes.new("ShaderNodeBackground")
        bg.inputs["Strength"].default_value = params["strength"]
        out = nodes.new("ShaderNodeOutputWorld")
        links.new(sky.outputs["Color"], bg.inputs["Color"])
        links.new(bg.outputs["Background"], out.inputs["Surface"])
        return render_world_panorama(world, w, height=h, samples=params["samples"])
    finally:
        bpy.data.worlds.remove(world)


__all__ = ["PANORAMA_SCENE", "SKY_TYPES", "cache_folder", "render_sky", "render_world_panorama", "sun_rotation"]
