"""Simulated acquisitions: procedural stained glass, controlled illumination, noise.

The paper validates its recoveries on ground-truth LTMs observed through "a gaussian random
ensemble" (Sec. VII-A). This module reproduces that set-up end to end:

>>> import vitrail, vitrail.simulate as sim
>>> g = vitrail.BandGeometry(camera_size=(64, 64), light_size=(32, 32), window=9)
>>> slab = sim.glass(g, channels=3, seed=1)                  # ground truth (SimulatedGlass)
>>> L = sim.patterns("gaussian", 105, light_size=(32, 32))   # (105, 32, 32, 1)
>>> Y = sim.observe(slab.ltm, L, noise=0.01, seed=2)         # 1 % Gaussian noise
>>> est = vitrail.recover_banded(Y, L, g)                    # doctest: +SKIP
>>> vitrail.snr(slab.ltm, est)                               # doctest: +SKIP

Glass model (see ``vitrail/simulate/glass.h``): camera pixel n sees a unit-mass PSF centred at
its light position plus a smooth surface shift (|shift| < ``shift_amplitude``), scaled by its
per-channel transmittance. The PSF is an anisotropic Gaussian (sigma varying log-normally over
the slab) integrated per window cell and truncated to ``support_radius``; bubbles add a
displaced secondary lobe; corrosion widens and darkens it; grisaille paint darkens and scatters;
lead came is opaque. Every random choice comes from the layout ``seed`` through counter-based
draws, so results are identical across platforms and thread counts, and two slabs of one
:class:`GlassMaterial` with different seeds are two pieces of the same material.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as _np

from . import _vitrail
from ._vitrail import GlassLayout, GlassMaterial, NoiseModel, PatternKind  # noqa: F401 (re-exported)

#: Names of the classes in :attr:`SimulatedGlass.labels`.
LABELS = {0: "glass", 1: "lead", 2: "paint", 3: "bubble", 4: "corrosion"}
GLASS, LEAD, PAINT, BUBBLE, CORROSION = 0, 1, 2, 3, 4

_PRESETS = {
    "heterogeneous": GlassMaterial.heterogeneous,
    "homogeneous": GlassMaterial.homogeneous,
    "clear": GlassMaterial.clear,
}
_LAYOUT_FIELDS = ("pane_size", "lead_width", "paint_fraction", "paint_transmittance", "paint_scatter", "palette")
_KINDS = {
    "gaussian": PatternKind.GAUSSIAN,
    "uniform": PatternKind.UNIFORM,
    "bernoulli": PatternKind.BERNOULLI,
    "hadamard": PatternKind.HADAMARD,
}
_MODELS = {
    "none": NoiseModel.Kind.NONE,
    "gaussian": NoiseModel.Kind.GAUSSIAN,
    "poisson_gaussian": NoiseModel.Kind.POISSON_GAUSSIAN,
    "poisson-gaussian": NoiseModel.Kind.POISSON_GAUSSIAN,
}


@dataclass(frozen=True)
class SimulatedGlass:
    """A simulated slab: its ground-truth LTM and the per-pixel truth behind it.

    Attributes
    ----------
    ltm : vitrail.Ltm
        The per-channel banded ground truth (C = 1 or 3).
    labels : ndarray (H_c, W_c) uint8
        Class per pixel: 0 glass, 1 lead, 2 paint, 3 bubble, 4 corrosion (see :data:`LABELS`;
        the first that applies in the order lead, bubble, paint, corrosion).
    shifts : ndarray (H_c, W_c, 2) float32
        Surface shift (s_u, s_v) of each pixel's PSF centre, in light pixels.
    transmittance : ndarray (H_c, W_c, C) float32
        Mass of each LTM row per channel (0 on lead).
    material : GlassMaterial
    layout : GlassLayout
    """

    ltm: Any
    labels: _np.ndarray
    shifts: _np.ndarray
    transmittance: _np.ndarray
    material: GlassMaterial
    layout: GlassLayout

    @property
    def geometry(self):
        return self.ltm.geometry


def _material(preset: Union[str, GlassMaterial, Mapping[str, float]] = "heterogeneous", **fields) -> GlassMaterial:
    """A :class:`GlassMaterial` from a preset name, a material or a dict, with ``fields`` overridden.

    Presets: ``"heterogeneous"`` (default: sigma ~0.8 light px varying over the slab, support
    radius 3, bubbles, corrosion, shifts up to 0.75 light px), ``"homogeneous"`` (one PSF
    everywhere: the Toeplitz case of Fig. 3c), ``"clear"`` (delta PSF: transparent coloured glass).

    Fields (light pixels): sigma, sigma_spread, anisotropy, support_radius, feature_scale,
    transmittance_variation, bubble_density (per 1000 light px), bubble_radius,
    bubble_displacement, bubble_lobe_weight, corrosion_coverage, corrosion_strength,
    shift_amplitude.
    """
    if isinstance(preset, GlassMaterial):
        base = preset
    elif isinstance(preset, str):
        try:
            base = _PRESETS[preset.lower()]()
        except KeyError:
            raise ValueError(f"material: unknown preset {preset!r}; expected one of {sorted(_PRESETS)}") from None
    elif isinstance(preset, Mapping):
        base = GlassMaterial(**dict(preset))
    else:
        raise ValueError(f"material: expected a preset name, a GlassMaterial or a dict, got {type(preset).__name__}")
    return base.replace(**fields)


material = _material


def layout(seed: int = 0, **fields) -> GlassLayout:
    """A :class:`GlassLayout` with the given fields (pane_size, lead_width, paint_fraction,
    paint_transmittance, paint_scatter in camera px / fractions; palette as (r, g, b) tuples)."""
    if seed < 0:
        raise ValueError(f"layout: seed must be >= 0, got {seed}")
    return GlassLayout(seed=int(seed), **fields)


def glass(geometry, channels: int = 3, material: Union[str, GlassMaterial, Mapping[str, float]] = "heterogeneous",
          seed: int = 0, *, layout: Optional[GlassLayout] = None, pane_size: Optional[float] = None,
          lead_width: Optional[float] = None, paint_fraction: Optional[float] = None,
          paint_transmittance: Optional[float] = None, paint_scatter: Optional[float] = None,
          palette: Optional[Sequence[Tuple[float, float, float]]] = None, threads: int = 0,
          **material_fields) -> SimulatedGlass:
    """Simulates a stained-glass slab: a ground-truth LTM on ``geometry``.

    Parameters
    ----------
    geometry : vitrail.BandGeometry
    channels : int
        1 (grey: mean of the pane colours) or 3 (RGB).
    material : str, GlassMaterial or dict
        Preset name (``"heterogeneous"``, ``"homogeneous"``, ``"clear"``), a material, or a dict of
        fields; ``material_fields`` (e.g. ``sigma=1.0, bubble_density=0``) override it.
    seed : int
        Drives every random choice of the slab (ignored when ``layout`` is given: its seed rules).
    layout : GlassLayout, optional
        The full layout; otherwise the defaults with the layout keywords below.
    pane_size, lead_width : float
        Pane diameter and lead width in camera pixels (defaults 32 and 2; pane_size 0 = one pane).
    paint_fraction, paint_transmittance, paint_scatter : float
        Grisaille coverage (0.08), transmittance factor (0.3) and extra sigma in light px (0.5).
    palette : sequence of (r, g, b)
        Pane transmittances in (0, 1].
    threads : int
        0 uses every core.

    Returns
    -------
    SimulatedGlass
    """
    mat = _material(material, **material_fields)
    overrides = {k: v for k, v in dict(pane_size=pane_size, lead_width=lead_width, paint_fraction=paint_fraction,
                                       paint_transmittance=paint_transmittance, paint_scatter=paint_scatter,
                                       palette=palette).items() if v is not None}
    if layout is None:
        if int(seed) < 0:
            raise ValueError(f"glass: seed must be >= 0, got {seed}")
        lay = GlassLayout(seed=int(seed), **overrides)
    else:
        if not isinstance(layout, GlassLayout):
            raise ValueError(f"glass: layout must be a GlassLayout, got {type(layout).__name__}")
        lay = layout.replace(**overrides)
    if palette is not None:
        arr = _np.asarray(palette, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"glass: palette must be a sequence of (r, g, b), got shape {arr.shape}")
    ltm, labels, shifts, trans = _vitrail.simulate_glass(geometry, int(channels), mat, lay, threads)
    return SimulatedGlass(ltm=ltm, labels=labels, shifts=shifts, transmittance=trans, material=mat, layout=lay)


def patterns(kind: Union[str, PatternKind], count: int, light_size: Tuple[int, int], channels: int = 1,
             seed: int = 0, *, independent_channels: bool = False, threads: int = 0) -> _np.ndarray:
    """A controlled illumination ensemble, float32 ``(count, H_l, W_l, channels)``.

    Parameters
    ----------
    kind : {"gaussian", "uniform", "bernoulli", "hadamard"} or PatternKind
        ``gaussian``: i.i.d. N(0, 1), as the paper simulates (not physically realisable: a
        projector emits no negative light). ``uniform``: U[0, 1]. ``bernoulli``: {0, 1}, p = 1/2.
        ``hadamard``: rows of a Sylvester Hadamard matrix of order n = next power of two >= M
        (M = W_l H_l), mapped to {0, 1}, rows in seeded random order skipping the all-ones row
        (which comes last only when count = n), columns scrambled by a seeded permutation;
        count <= n.
    count : int
        Number of patterns P.
    light_size : (W_l, H_l)
        Light-plane size (``geometry.light_size``).
    channels : int
        With more than one, the same white pattern is replicated in each channel unless
        ``independent_channels``.
    seed : int
    """
    if isinstance(kind, str):
        try:
            k = _KINDS[kind.lower()]
        except KeyError:
            raise ValueError(f"patterns: unknown kind {kind!r}; expected one of {sorted(_KINDS)}") from None
    elif isinstance(kind, PatternKind):
        k = kind
    else:
        raise ValueError(f"patterns: kind must be a name or a PatternKind, got {type(kind).__name__}")
    if int(seed) < 0:
        raise ValueError(f"patterns: seed must be >= 0, got {seed}")
    try:
        w, h = (int(v) for v in light_size)
    except (TypeError, ValueError):
        raise ValueError(f"patterns: light_size must be (W_l, H_l), got {light_size!r}") from None
    return _vitrail.make_patterns(k, int(count), (w, h), int(channels), int(seed), bool(independent_channels), threads)


def hadamard_order(light_pixels: int) -> int:
    """The Hadamard order used for ``light_pixels`` pixels: the next power of two."""
    return _vitrail.hadamard_order(int(light_pixels))


def noise_model(noise: Union[float, None, NoiseModel] = 0.01, seed: int = 0, model: str = "gaussian",
                clip: Optional[float] = None, gain: float = 1e-3, read_noise: float = 0.0) -> NoiseModel:
    """The :class:`NoiseModel` that :func:`observe` builds from its keywords."""
    if isinstance(noise, NoiseModel):
        return noise
    if int(seed) < 0:
        raise ValueError(f"observe: seed must be >= 0, got {seed}")
    try:
        kind = _MODELS[str(model).lower()]
    except KeyError:
        raise ValueError(f"observe: unknown model {model!r}; expected one of {sorted(set(_MODELS) - {'poisson-gaussian'})}") from None
    level = 0.0 if noise is None else float(noise)
    if kind == NoiseModel.Kind.GAUSSIAN and level == 0:
        kind = NoiseModel.Kind.NONE
    if clip is not None and not float(clip) > 0:
        raise ValueError(f"observe: clip must be > 0 (or None for no clipping), got {clip}")
    return NoiseModel(kind=kind, level=level, gain=float(gain), read_noise=float(read_noise),
                      clip=0.0 if clip is None else float(clip), seed=int(seed))


def observe(ltm, L, noise: Union[float, None, NoiseModel] = 0.01, seed: int = 0, model: str = "gaussian",
            clip: Optional[float] = None, gain: float = 1e-3, read_noise: float = 0.0,
            threads: int = 0) -> _np.ndarray:
    """Simulated observations ``Y = T L`` (eq. 2) plus noise, float32 ``(P, H_c, W_c, C)``.

    Parameters
    ----------
    ltm : vitrail.Ltm
    L : array (P, H_l, W_l, C) or (P, H_l, W_l, 1)
    noise : float, None or NoiseModel
        ``model="gaussian"``: noise std relative to the RMS of the clean observations, per
        channel over all frames and pixels (the paper's "1 % noise" is 0.01); 0 or None gives
        ``ltm.relight_stack(L)`` exactly. A :class:`NoiseModel` overrides every other keyword.
    seed : int
        Seed of the noise (deterministic whatever ``threads``).
    model : {"gaussian", "poisson_gaussian", "none"}
        ``poisson_gaussian``: ``gain * Poisson(y / gain) + read_noise * N(0, 1)`` — a camera with
        ``gain`` units per photo-electron; ``noise`` is then ignored.
    clip : float, optional
        Saturation: values above it are set to it.
    """
    nm = noise_model(noise, seed=seed, model=model, clip=clip, gain=gain, read_noise=read_noise)
    return _vitrail.observe(ltm, L, nm, threads)


def add_noise(Y, noise: Union[float, NoiseModel] = 0.01, seed: int = 0, model: str = "gaussian",
              clip: Optional[float] = None, gain: float = 1e-3, read_noise: float = 0.0,
              threads: int = 0) -> _np.ndarray:
    """A noisy copy of clean observations ``Y`` (P, H, W, C), with :func:`observe`'s noise keywords."""
    nm = noise_model(noise, seed=seed, model=model, clip=clip, gain=gain, read_noise=read_noise)
    return _vitrail.add_noise(Y, nm, threads)


# ------------------------------------------------------------------------------------------
# Natural illumination (issue 4): time-lapses of the light behind a window, from real HDRIs or
# Blender's sky model; see ``vitrail/simulate/sky.h`` for the model and its conventions.

#: HDRIs shipped inside the bpy wheel (``bpy/5.0/datafiles/studiolights/world``).
BUNDLED_HDRIS = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")
_SUN_MODES = ("auto", "add", "replace", "keep", "none")
#: The default window: facing south, tilted 20° up (world axes +X east, +Y north, +Z up).
WINDOW_NORMAL = (0.0, -0.9396926207859084, 0.3420201433256687)


def bundled_hdri_dir() -> str:
    """Folder of the HDRIs bundled with the bpy wheel (found without importing bpy)."""
    import importlib.util
    import os

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise FileNotFoundError("bundled HDRIs: the bpy package is not installed, so its studio lights are not "
                                "available; pass hdri= a file path or an (H, W, 3) array")
    return os.path.join(os.path.dirname(spec.origin), "5.0", "datafiles", "studiolights", "world")


def hdri_path(name: str) -> str:
    """Path of a bundled HDRI by name (one of :data:`BUNDLED_HDRIS`)."""
    import os

    if name not in BUNDLED_HDRIS:
        raise ValueError(f"hdri: unknown bundled HDRI {name!r}; expected one of {list(BUNDLED_HDRIS)} or a file path")
    path = os.path.join(bundled_hdri_dir(), name + ".exr")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"hdri: bundled HDRI {name!r} not found at {path}")
    return path


def load_hdri(hdri) -> _np.ndarray:
    """An equirectangular HDRI as float32 ``(H, W, 3)``, row 0 at the top (the zenith).

    ``hdri``: a bundled name (:data:`BUNDLED_HDRIS`), a file path (OpenEXR natively; other formats
    through ``vitrail.read_image`` where available), or an array ``(H, W, 3)`` (or ``(H, W, 4)``,
    alpha dropped).
    """
    import os

    if isinstance(hdri, _np.ndarray):
        arr = _np.asarray(hdri, dtype=_np.float32)
        if arr.ndim != 3 or arr.shape[2] not in (3, 4):
            raise ValueError(f"hdri: expected an (H, W, 3) array, got shape {arr.shape}")
        return _np.ascontiguousarray(arr[..., :3])
    if not isinstance(hdri, (str, os.PathLike)):
        raise ValueError(f"hdri: expected a bundled name, a path or an array, got {type(hdri).__name__}")
    path = os.fspath(hdri)
    if path in BUNDLED_HDRIS:
        path = hdri_path(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"hdri: {path!r} does not exist (bundled names: {list(BUNDLED_HDRIS)})")
    if path.lower().endswith(".exr"):
        return _vitrail.load_environment(path)
    reader = getattr(_vitrail, "read_image", None)
    if reader is None:
        raise ValueError(f"hdri: {path!r} is not OpenEXR and this build has no image reader for other formats")
    img = _np.asarray(reader(path), dtype=_np.float32)
    if img.ndim == 2 or img.shape[2] == 1:
        img = _np.repeat(img.reshape(img.shape[0], img.shape[1], 1), 3, axis=2)
    return load_hdri(img)


class FramesInfo(list):
    """The per-frame dicts of :func:`natural_illumination`, plus the ensemble's ``metadata``.

    Each frame: ``index, hours, solar_hour, day_of_year, sun_azimuth, sun_elevation, daylight,
    colour_temperature, cloud_cover, turbidity, sun_irradiance, night, sun_behind, planted
    ("night" / "sun_behind" / ""), offset (parallax, light px), mean_radiance (r, g, b)``.
    ``metadata``: ``source, hdri, condition_number`` (median per channel of cond(L_n L_nᵀ) over
    windows of ``condition_window``), ``condition`` (median/min/max per channel), options.
    """

    def __init__(self, frames=(), metadata=None):
        super().__init__(frames)
        self.metadata = dict(metadata or {})

    def planted(self, kind: str):
        """Indices of the frames planted as ``kind`` ("night" or "sun_behind")."""
        return [f["index"] for f in self if f["planted"] == kind]


def natural_illumination(light_size, frames: int = 105, *, hdri="sunrise", source: str = "hdri",
                         days: float = 1.5, start_hour: float = 6.0, day_of_year: float = 172.0,
                         latitude: float = 46.5, hours=(0.0, 24.0), normal=WINDOW_NORMAL, up=(0.0, 0.0, 1.0),
                         fov: float = 60.0, rotation: float = 0.0, sun: str = "auto", sun_strength: float = 8.0,
                         reference_elevation: float = 35.0, night_level: float = 1e-4, cloud_cover: float = 0.35,
                         weather_variability: float = 0.5, turbidity: float = 3.0, cloud_scale: float = 1.5,
                         wind_speed: float = 0.6, parallax: float = 0.5, channel_contrast=(1.0, 1.0, 1.0),
                         night_frames=(), sun_behind_frames=(), seed: int = 0, channels: int = 3, samples: int = 4,
                         condition_window: int = 9, sky_type: str = "MULTIPLE_SCATTERING", sky_size=(256, 128),
                         sky_samples: int = 16, cache_dir=None, threads: int = 0, progress=None):
    """A natural illumination ensemble: the light behind a window over a time-lapse.

    Parameters
    ----------
    light_size : (W_l, H_l)
        Light-plane size (``geometry.light_size``).
    frames : int
        P.
    hdri : bundled name, path, array (H, W, 3) or None
        The environment (``source="hdri"``): a static HDRI whose sky is modulated per frame
        (daylight level and colour temperature from the sun's elevation relative to
        ``reference_elevation``, clouds, aureole, sun disc). Ignored for ``"blender_sky"``;
        None means ``source="blender_sky"``.
    source : {"hdri", "blender_sky"}
        ``"blender_sky"`` renders Blender's Sky Texture (``sky_type`` "MULTIPLE_SCATTERING" or
        "HOSEK_WILKIE", ...) for each frame's sun with Cycles, ``sky_size`` pixels and
        ``sky_samples`` samples, cached on disk (``cache_dir``; see :mod:`vitrail.blender_sky`).
    days, start_hour, day_of_year, latitude, hours
        The time-lapse: ``frames`` spread evenly over ``days`` days from ``start_hour`` (local
        solar time), inside the daily shooting ``hours`` (from, to); (0, 24) includes the nights.
    normal, up, fov, rotation
        The window: it looks along ``normal`` (from the glass toward the scene behind it; world
        axes +X east, +Y north, +Z up), with ``up``; ``fov`` (degrees) is the light plane's
        horizontal field of view; ``rotation`` turns the HDRI about +Z (degrees, as Blender's).
    sun : {"auto", "add", "replace", "keep", "none"}
        "auto": the HDRI's own sun (if it has one) is clipped out and an analytic disc follows
        the sun's path ("replace"); "add" keeps the map and adds the disc; "keep" leaves the map's
        sun where it is; "none" has no sun.
    sun_strength : float
        Direct normal irradiance of the clear-sky sun at the zenith, in units of π × the map's
        mean upper-hemisphere radiance (a clear day: 5-10).
    night_level : float
        Night radiance relative to the day.
    cloud_cover, weather_variability, turbidity, cloud_scale, wind_speed
        Weather: mean cover in [0, 1], how far cover and turbidity wander (smoothly, over hours),
        haze of the sun's path (reddens a low sun), the cloud pattern's size and drift.
    parallax : float
        Amplitude (light px) of slow sub-pixel shifts of the environment.
    channel_contrast : (r, g, b)
        The conditioning knob: each frame's spatial detail about its mean is scaled per channel,
        so a factor k raises that channel's window condition numbers by about 1/k².
    night_frames, sun_behind_frames : sequences of int
        Frames planted as night (sun at −20°) or with the sun inside the window's view.
    seed : int
        Every random choice (weather, clouds, parallax, planted suns) is a pure function of it.
    channels : 1 or 3
        1 gives the Rec.709 luminance.
    samples : int
        Stratified samples per light pixel and axis.
    condition_window : int
        Window (odd) of the Grams whose condition numbers are reported.
    progress : callable(fraction) -> bool | None

    Returns
    -------
    L : float32 (P, H_l, W_l, channels)
        Scene-linear radiance in the map's units.
    frames_info : FramesInfo
        A list of per-frame dicts with ``.metadata`` (condition numbers per channel, source).
    """
    try:
        w, h = (int(v) for v in light_size)
    except (TypeError, ValueError):
        raise ValueError(f"natural_illumination: light_size must be (W_l, H_l), got {light_size!r}") from None
    if channels not in (1, 3):
        raise ValueError(f"natural_illumination: channels must be 1 or 3, got {channels}")
    if sun not in _SUN_MODES:
        raise ValueError(f"natural_illumination: sun must be one of {list(_SUN_MODES)}, got {sun!r}")
    if int(seed) < 0:
        raise ValueError(f"natural_illumination: seed must be >= 0, got {seed}")
    opts = dict(frames=int(frames), days=float(days), start_hour=float(start_hour), day_of_year=float(day_of_year),
                latitude=float(latitude), hours=tuple(float(v) for v in hours), normal=tuple(normal), up=tuple(up),
                fov=float(fov), rotation=float(rotation), sun=sun, sun_strength=float(sun_strength),
                reference_elevation=float(reference_elevation), night_level=float(night_level),
                cloud_cover=float(cloud_cover), weather_variability=float(weather_variability),
                turbidity=float(turbidity), cloud_scale=float(cloud_scale), wind_speed=float(wind_speed),
                parallax=float(parallax), channel_contrast=tuple(float(v) for v in channel_contrast),
                night_frames=[int(i) for i in night_frames], sun_behind_frames=[int(i) for i in sun_behind_frames],
                seed=int(seed), samples=int(samples), threads=int(threads))
    if source == "hdri" and hdri is None:
        source = "blender_sky"  # no map given: Blender's physical sky model
    if source == "hdri":
        env = load_hdri(hdri)
        L, info, cond, window = _vitrail.natural_illumination(env, (w, h), opts, int(condition_window), progress)
        hdri_name = hdri if isinstance(hdri, str) else ("array" if isinstance(hdri, _np.ndarray) else str(hdri))
    elif source == "blender_sky":
        from . import blender_sky

        schedule = _vitrail.natural_schedule(opts)
        skies = [blender_sky.render_sky(f["sun_elevation"], f["sun_azimuth"], sky_type=sky_type, size=sky_size,
                                        samples=sky_samples, turbidity=f["turbidity"], cache_dir=cache_dir)
                 for f in schedule]
        L, info, cond, window = _vitrail.natural_illumination_skies(skies, (w, h), opts, int(condition_window),
                                                                    progress)
        hdri_name = f"blender:{sky_type}"
    else:
        raise ValueError(f"natural_illumination: source must be 'hdri' or 'blender_sky', got {source!r}")
    if channels == 1:
        L = _np.ascontiguousarray((L @ _np.array([0.2126, 0.7152, 0.0722], _np.float32))[..., None])
        cond = _vitrail.window_condition_numbers(L, int(window))
    names = ("R", "G", "B") if channels == 3 else ("Y",)
    meta = dict(source=source, hdri=hdri_name, condition_window=int(window),
                condition_number={n: c["median"] for n, c in zip(names, cond)},
                condition={n: c for n, c in zip(names, cond)}, options=opts)
    return L, FramesInfo(info, meta)


def condition_numbers(L, window: int = 9, max_windows: int = 64):
    """Per-channel condition numbers of the window Grams L_n L_nᵀ of an ensemble ``(P, H, W, C)``:
    a list of ``{median, min, max, windows}`` (singular windows count as 1e16)."""
    return _vitrail.window_condition_numbers(L, int(window), int(max_windows))


def sky_hdri(sun_elevation: float = 35.0, sun_azimuth: float = 180.0, *, source: str = "blender_sky",
             hdri="sunrise", sky_type: str = "MULTIPLE_SCATTERING", size=(256, 128), samples: int = 16,
             turbidity: float = 3.0, cache_dir=None) -> _np.ndarray:
    """An equirectangular sky ``(H, W, 3)`` for one sun position (degrees; azimuth from north
    toward east): Blender's Sky Texture rendered with Cycles (``source="blender_sky"``, cached on
    disk), or a bundled/given HDRI (``source="hdri"``) returned as loaded."""
    if source == "blender_sky":
        from . import blender_sky

        return blender_sky.render_sky(float(sun_elevation), float(sun_azimuth), sky_type=sky_type, size=size,
                                      samples=samples, turbidity=turbidity, cache_dir=cache_dir)
    if source == "hdri":
        return load_hdri(hdri)
    raise ValueError(f"sky_hdri: source must be 'blender_sky' or 'hdri', got {source!r}")


def light_plane(hdri, light_size, *, normal=WINDOW_NORMAL, up=(0.0, 0.0, 1.0), fov: float = 60.0,
                rotation: float = 0.0, samples: int = 4, offset=(0.0, 0.0)) -> _np.ndarray:
    """The light plane ``(H_l, W_l, 3)`` behind a window, sampled from an equirectangular map
    (no time-lapse: the map as it is). See :func:`natural_illumination` for the window keywords."""
    return sample_light_plane(load_hdri(hdri), light_size, normal=normal, up=up, fov=fov, rotation=rotation,
                              samples=samples, offset=offset)


def sample_light_plane(env, light_size, *, normal=WINDOW_NORMAL, up=(0.0, 0.0, 1.0), fov: float = 60.0,
                       rotation: float = 0.0, samples: int = 4, offset=(0.0, 0.0), transform=None,
                       translation=None, projection: str = "equirectangular", threads: int = 0) -> _np.ndarray:
    """The light plane ``(H_l, W_l, 3)`` behind a window from an environment array ``(H, W, 3)``.

    The one light-plane model of VITRAIL (the Blender node and the time-lapse use it too): the
    window looks along ``normal`` with ``up``; light pixel (j, i) looks along
    ``normalize(n + x r + y up')``, ``x = (2 (j + ½) / W_l − 1) tan(fov / 2)``,
    ``y = (1 − 2 (i + ½) / H_l) tan(fov / 2) H_l / W_l``, ``r = n × up'``; ``fov`` is horizontal,
    in degrees. Each pixel averages ``samples²`` stratified directions. ``rotation`` turns the map
    about +Z (degrees); ``transform`` (3 × 3) and ``translation`` then map the direction to the
    lookup vector as a Blender Mapping node does. ``projection``: "equirectangular" (Blender's
    mapping) or "mirror_ball".
    """
    w, h = (int(v) for v in light_size)
    return _vitrail.sample_light_plane(_np.ascontiguousarray(env, dtype=_np.float32), (w, h),
                                       tuple(float(v) for v in normal), tuple(float(v) for v in up), float(fov),
                                       float(rotation), int(samples), tuple(float(v) for v in offset),
                                       transform=None if transform is None else _np.asarray(transform, _np.float64),
                                       translation=None if translation is None else
                                       tuple(float(v) for v in translation),
                                       projection=str(projection), threads=int(threads))


def prefilter_environment(env, pixel_angle: float, samples: int = 1) -> _np.ndarray:
    """``env`` (H, W, 3) box-halved while its pixels stay smaller than a light-plane sample
    (``pixel_angle`` radians per light pixel / ``samples``): read without aliasing."""
    return _vitrail.prefilter_environment(_np.ascontiguousarray(env, dtype=_np.float32), float(pixel_angle),
                                          int(samples))


def solar_position(day_of_year: float, solar_hour: float, latitude: float):
    """(azimuth, elevation) of the sun in degrees (azimuth from north toward east)."""
    return _vitrail.solar_position(float(day_of_year), float(solar_hour), float(latitude))



__all__ = [
    "BUBBLE", "CORROSION", "GLASS", "GlassLayout", "GlassMaterial", "LABELS", "LEAD", "NoiseModel", "PAINT",
    "PatternKind", "SimulatedGlass", "add_noise", "glass", "hadamard_order", "layout", "material", "noise_model",
    "observe", "patterns",
]
__all__ += ["BUNDLED_HDRIS", "FramesInfo", "condition_numbers", "hdri_path", "light_plane", "load_hdri",
            "natural_illumination", "prefilter_environment", "sample_light_plane", "sky_hdri", "solar_position"]
