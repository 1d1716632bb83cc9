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


__all__ = [
    "BUBBLE", "CORROSION", "GLASS", "GlassLayout", "GlassMaterial", "LABELS", "LEAD", "NoiseModel", "PAINT",
    "PatternKind", "SimulatedGlass", "add_noise", "glass", "hadamard_order", "layout", "material", "noise_model",
    "observe", "patterns",
]
