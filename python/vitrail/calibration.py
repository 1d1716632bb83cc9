"""Camera-to-light calibration from structured light: where each camera pixel looks (docs/method.md, "Calibration").

Show :func:`calibration_patterns` on the light plane, photograph each frame, and
:func:`calibrate` decodes every camera pixel's light-plane position through the glass's blur and
colour, then fits a homography, or a homography with lens distortion where the data support it.
:func:`calibrate_from_points` fits a homography to four or more marked correspondences instead.

Conventions (``docs/conventions.md``, "Geometry"): camera pixel (x, y) has its centre at
(x + ½, y + ½); light pixel (column j, row i) covers [j, j+1) × [i, i+1), so a light position
(u, v) is that of ``BandGeometry.light_position`` and the anchor is (⌊u⌋, ⌊v⌋). Sizes are width
first, ``light_size=(W_l, H_l)``; arrays are ``(rows, columns, ...)``.

OpenCV and scipy are imported inside the functions that need them, so ``import vitrail`` does
not (they are the ``[calibration]`` extra, kept out of the Blender extension's wheel).

>>> L = vitrail.calibration_patterns((64, 48))                  # show these, capture Y  # doctest: +SKIP
>>> cal = vitrail.calibrate(Y, L, window=9)                      # doctest: +SKIP
>>> cal.report()["median_residual"], cal.model                   # doctest: +SKIP
>>> geometry = cal.geometry()                                    # doctest: +SKIP
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

DEFAULT_PERIOD = 8  # light pixels: phase precision against blur attenuation (exp(-2 pi^2 sigma^2 / p^2))
DEFAULT_STEPS = 4
_PATTERN_TOLERANCE = 2.5e-3  # accepts patterns that went through 8-bit files
_SAMPLE_PIXELS = 50_000  # pixels the global checks look at
_FIT_PIXELS = 40_000  # pixels the least-squares fits use
_BLOCK_ELEMENTS = 4_000_000  # float32 values per decoded row block (16 MB)
_MAX_SATURATED = 0.25  # share of the pixels that see light a frame may have clipped


# --------------------------------------------------------------------------------------------
# Patterns


def _pow2_floor(n: int) -> int:
    return 1 << (int(n).bit_length() - 1)


def _periods(light_size, period) -> Tuple[int, int]:
    """Per-axis periods (p_u, p_v): powers of two >= 2, each no longer than its axis."""
    W, H = (int(s) for s in light_size)
    if W < 2 or H < 2:
        raise ValueError(f"light_size must be at least (2, 2), got {tuple(light_size)}")
    if period is None:
        return min(DEFAULT_PERIOD, _pow2_floor(W)), min(DEFAULT_PERIOD, _pow2_floor(H))
    pu, pv = (period, period) if np.ndim(period) == 0 else tuple(period)
    out = []
    for name, p, length in (("u", pu, W), ("v", pv, H)):
        p = int(p)
        if p < 2 or p & (p - 1):
            raise ValueError(f"period ({name}) must be a power of two >= 2, got {p}")
        if p > _pow2_floor(length):
            raise ValueError(f"period ({name}) = {p} exceeds the light plane's {name} axis ({length} pixels)")
        out.append(p)
    return out[0], out[1]


def _gray_bits(length: int, p: int) -> int:
    """Gray bits of the half-period index floor(2 j / p): those of floor(j / p) plus one."""
    codes = -(-length // p)  # ceil: a last, partial period still gets its code
    return (codes - 1).bit_length() + 1


@dataclass(frozen=True)
class _Axis:
    name: str  # "u" (columns) or "v" (rows)
    length: int
    period: int
    gray: Tuple[Tuple[int, int, int], ...]  # (bit, frame, inverse frame), coarse to fine
    phase: Tuple[int, ...]  # frame indices of the N shifts


@dataclass(frozen=True)
class _Layout:
    light_size: Tuple[int, int]
    steps: int
    names: Tuple[str, ...]
    axes: Tuple[_Axis, _Axis]

    @property
    def periods(self) -> Tuple[int, int]:
        return self.axes[0].period, self.axes[1].period


def _layout(light_size, period=None, steps=DEFAULT_STEPS) -> _Layout:
    W, H = (int(s) for s in light_size)
    steps = int(steps)
    if steps < 4:
        raise ValueError(f"steps must be >= 4, got {steps}")
    names = ["white", "black"]
    axes = []
    for name, length, p in zip("uv", (W, H), _periods((W, H), period)):
        gray = []
        for bit in reversed(range(_gray_bits(length, p))):
            gray.append((bit, len(names), len(names) + 1))
            names += [f"{name}.gray{bit}", f"{name}.gray{bit}.inverse"]
        phase = tuple(range(len(names), len(names) + steps))
        names += [f"{name}.phase{k}" for k in range(steps)]
        axes.append(_Axis(name, length, p, tuple(gray), phase))
    return _Layout((W, H), steps, tuple(names), tuple(axes))


def _profile(layout: _Layout, index: int) -> Tuple[Optional[int], np.ndarray]:
    """Frame `index` as (axis 0 = u / 1 = v / None = uniform, 1-D float64 profile along it)."""
    if index == 0:
        return None, np.ones(1)
    if index == 1:
        return None, np.zeros(1)
    for a, axis in enumerate(layout.axes):
        j = np.arange(axis.length)
        for bit, f, inv in axis.gray:
            if index in (f, inv):
                k1 = (2 * j) // axis.period
                on = ((k1 ^ (k1 >> 1)) >> bit) & 1
                return a, (on if index == f else 1 - on).astype(np.float64)
        if index in axis.phase:
            k = index - axis.phase[0]
            theta = 2 * np.pi * (j + 0.5) / axis.period - 2 * np.pi * k / layout.steps
            return a, 0.5 + 0.5 * np.cos(theta)
    raise IndexError(index)


def _frame(layout: _Layout, index: int) -> np.ndarray:
    W, H = layout.light_size
    a, prof = _profile(layout, index)
    if a is None:
        return np.full((H, W), prof[0], np.float32)
    prof = prof.astype(np.float32)
    return np.broadcast_to(prof[None, :] if a == 0 else prof[:, None], (H, W)).copy()


def calibration_frame_names(light_size, period=None, *, steps: int = DEFAULT_STEPS) -> List[str]:
    """Names of the frames of :func:`calibration_patterns`, in order (used in error messages)."""
    return list(_layout(light_size, period, steps).names)


def calibration_patterns(light_size, *, period=None, steps: int = DEFAULT_STEPS) -> np.ndarray:
    """The frames to show on the light plane for :func:`calibrate`: float32 ``(Q, H_l, W_l, 1)``.

    A deterministic function of (light_size, period, steps). In order:

    - ``white`` (all 1) and ``black`` (all 0);
    - for the u axis (columns j), then the v axis (rows i), with the axis' period p:

      - the Gray code of the half-period index ``k = floor(2 j / p)``, bit by bit from the most
        significant: frame ``u.gray{b}`` is bit b (1 = on), followed by ``u.gray{b}.inverse``.
        Its bits but the last (``u.gray0``) are the Gray code of the period index floor(j / p)
        (ceil(W_l / p) codes, so a partial last period is covered); the extra half-period bit
        makes errors at period boundaries harmless (complementary Gray code decoding);
      - ``u.phase0`` ... ``u.phase{N-1}``: ``0.5 + 0.5 cos(2 pi (j + 1/2) / p - 2 pi k / N)``,
        the sinusoid sampled at the pixel centres.

    Q = 2 + sum over the axes of (2 (bits) + N); names by :func:`calibration_frame_names`.

    Parameters
    ----------
    light_size : (W_l, H_l)
    period : int or (p_u, p_v), optional
        Powers of two, no longer than the axis. Default: 8, or the axis' largest power of two
        if it is shorter (a 6-pixel axis gets 4): short enough to give sub-pixel phase, long
        enough to survive the glass's blur (the sinusoid keeps exp(-2 pi^2 sigma^2 / p^2) of its
        contrast through a Gaussian blur of sigma light pixels: 0.5 at sigma = 1.5).
    steps : int
        N >= 4 phase shifts per axis.
    """
    layout = _layout(light_size, period, steps)
    W, H = layout.light_size
    out = np.empty((len(layout.names), H, W, 1), np.float32)
    for q in range(len(layout.names)):
        out[q, :, :, 0] = _frame(layout, q)
    return out


def _candidate_layouts(light_size, Q: int):
    W, H = light_size
    pus = [1 << k for k in range(1, int(W).bit_length()) if 1 << k <= W]
    pvs = [1 << k for k in range(1, int(H).bit_length()) if 1 << k <= H]
    default = _periods(light_size, None)
    found = []
    for pu in pus:
        for pv in pvs:
            rest = Q - 2 - 2 * _gray_bits(W, pu) - 2 * _gray_bits(H, pv)
            if rest >= 8 and rest % 2 == 0:
                found.append(_layout(light_size, (pu, pv), rest // 2))
    found.sort(key=lambda lay: (lay.periods != default, lay.steps != DEFAULT_STEPS))
    return found


def _match_patterns(patterns) -> _Layout:
    """The layout that generated `patterns` (period and steps read from the array), else ValueError."""
    P = np.asarray(patterns)
    if P.ndim != 4 or P.shape[3] != 1:
        raise ValueError(f"patterns must be (Q, H_l, W_l, 1) as calibration_patterns returns, got shape {P.shape}")
    Q, H, W = P.shape[:3]
    if W < 2 or H < 2:
        raise ValueError(f"patterns' light plane must be at least 2 x 2, got {W} x {H}")
    candidates = _candidate_layouts((W, H), Q)
    if not candidates:
        default = _layout((W, H))
        raise ValueError(
            f"patterns hold {Q} frames, which no calibration_patterns(light_size=({W}, {H}), period=..., "
            f"steps=...) has (the default has {len(default.names)})")
    best = None  # (frames matched, layout, first differing frame, its max difference, share of pixels)
    for lay in candidates:
        for q in range(Q):
            diff = np.abs(P[q, :, :, 0].astype(np.float64) - _frame(lay, q))
            if not np.all(diff <= _PATTERN_TOLERANCE):  # NaN fails too
                if best is None or q > best[0]:
                    bad = ~(diff <= _PATTERN_TOLERANCE)
                    best = (q, lay, q, float(np.nanmax(diff)) if np.any(np.isfinite(diff)) else float("nan"),
                            float(bad.mean()))
                break
        else:
            return lay
    _, lay, q, dmax, share = best
    raise ValueError(
        f"patterns are not calibration_patterns(({W}, {H}), period={lay.periods}, steps={lay.steps}) nor any other "
        f"period: frame {q} '{lay.names[q]}' differs (max |difference| {dmax:.3g} in {share:.1%} of its pixels)")


# --------------------------------------------------------------------------------------------
# Per-pixel decoding


def _decode(frames: np.ndarray, layout: _Layout) -> Dict[str, np.ndarray]:
    """Decode pixels `frames` (Q, n, C), black-subtracted weighting by each pixel's white - black.

    Returns per pixel: ``pos`` (n, 2) light (u, v), ``contrast`` (channel sum of white - black),
    ``confidence`` parts ``gray`` and ``phase`` (n, 2 axes each; phase from the sinusoid's
    ``modulation``, 1 unblurred), ``consistent`` (n, 2): the phase-derived half-period index
    within one of the Gray code's.
    """
    frames = frames.astype(np.float64)
    black = frames[1]
    w = np.maximum(frames[0] - black, 0.0)  # (n, C): the channels' weights (matched filter)
    energy = np.einsum("nc,nc->n", w, w)
    safe = np.where(energy > 0, energy, np.inf)

    def signal(q):  # the pixel's response to frame q, in units of its response to white
        return np.einsum("nc,nc->n", frames[q] - black, w) / safe

    n = frames.shape[1]
    pos = np.empty((n, 2))
    gray_conf = np.empty((n, 2))
    modulation = np.empty((n, 2))
    consistent = np.empty((n, 2), bool)
    outside = np.empty((n, 2))
    phase_misfit = np.empty((n, 2))
    for a, axis in enumerate(layout.axes):
        p = axis.period
        k1 = np.zeros(n, np.int64)
        binary = np.zeros(n, np.int64)
        margins = []
        for _, f, inv in axis.gray:
            m = signal(f) - signal(inv)
            binary = binary ^ (m > 0)  # Gray to binary, most significant bit first
            k1 = 2 * k1 + binary
            margins.append(np.abs(m))
        margins = np.sort(np.array(margins), axis=0)
        # Gray codes change one bit at a time: at most one bit may sit on its own transition, so
        # the second weakest margin says whether the code as a whole is readable.
        gray_conf[:, a] = np.clip(margins[1] / 0.5, 0, 1) if len(margins) > 1 else 1.0
        delta = 2 * np.pi * np.arange(layout.steps) / layout.steps
        shifts = np.array([signal(q) for q in axis.phase])  # (N, n)
        S = np.sin(delta) @ shifts
        Cc = np.cos(delta) @ shifts
        # What A + B cos(theta - delta_k) cannot explain: zero for shifts in the right order.
        fit = shifts.mean(axis=0) + (2 / layout.steps) * (np.outer(np.cos(delta), Cc) + np.outer(np.sin(delta), S))
        phase_misfit[:, a] = np.sqrt(np.mean((shifts - fit) ** 2, axis=0))
        frac = np.mod(np.arctan2(S, Cc), 2 * np.pi) * (p / (2 * np.pi))  # in [0, p)
        modulation[:, a] = 2 * np.hypot(S, Cc) / layout.steps / 0.5  # 1 for an unblurred sinusoid
        # Unwrap: mid-period, the period index floor(u / p) (bits but the last) is far from its
        # transitions; near the wrap, the index of u + p/2, floor((k1 + 1) / 2), is.
        middle = (frac >= p / 4) & (frac < 3 * p / 4)
        ref = np.where(middle, (k1 >> 1) * p + p / 2, ((k1 + 1) >> 1) * p)
        u = np.rint((ref - frac) / p) * p + frac
        pos[:, a] = u
        # Distance from the phase's position to the Gray code's half-period cell: ~0 where they agree.
        outside[:, a] = np.maximum(np.maximum(k1 * (p / 2) - u, u - (k1 + 1) * (p / 2)), 0)
        consistent[:, a] = outside[:, a] <= p / 4
    return dict(pos=pos, contrast=(frames[0] - black).sum(axis=1), gray=gray_conf, modulation=modulation,
                phase=np.clip(modulation / 0.5, 0, 1), consistent=consistent, outside=outside,
                phase_misfit=phase_misfit)


class _StackRows:
    """A (Q, H, W, C) stack source (``frames``, ``size`` (W, H), ``channels``, ``read(frame, x, y,
    w, h)``: a FileStackSource, a manifest's calibration_frames()) seen as rows to read on demand,
    so that calibration holds one row block of every frame at a time, not the whole stack."""

    def __init__(self, source):
        self.source = source
        W, H = (int(v) for v in source.size)
        self.shape = (int(source.frames), H, W, int(source.channels))
        self.ndim, self.dtype = 4, np.dtype(np.float32)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        W = self.shape[2]
        return np.stack([np.asarray(self.source.read(q, 0, r0, W, r1 - r0), np.float32)
                         for q in range(self.shape[0])])


def _rows(Y, r0: int, r1: int) -> np.ndarray:
    """Rows [r0, r1) of every frame of Y (an array or _StackRows), float32 (Q, r1 - r0, W, C)."""
    return Y.rows(r0, r1) if isinstance(Y, _StackRows) else np.asarray(Y[:, r0:r1], np.float32)


def _blocks(H: int, per_row: int):
    rows = max(1, _BLOCK_ELEMENTS // max(1, per_row))
    for r0 in range(0, H, rows):
        yield r0, min(H, r0 + rows)


def _ranges(mask: np.ndarray) -> str:
    """'camera pixels x a-b, y c-d (n pixels)' of a (H, W) mask."""
    ys, xs = np.nonzero(mask)
    return f"camera pixels x {xs.min()}-{xs.max()}, y {ys.min()}-{ys.max()} ({len(xs)} pixels)"


def _list_frames(items) -> str:
    return ", ".join(f"'{name}' ({share:.1%} of pixels)" for name, share in items)


# --------------------------------------------------------------------------------------------
# Models: light = H'(D(q)), q = (p - c) / s, p the camera pixel centre, c the camera centre


def _normaliser(camera_size):
    W, H = camera_size
    c = np.array([W / 2.0, H / 2.0])
    s = max(W, H) / 2.0
    T = np.array([[1 / s, 0, -c[0] / s], [0, 1 / s, -c[1] / s], [0, 0, 1.0]])  # p -> q
    return c, s, T


def _distort(q: np.ndarray, d) -> np.ndarray:
    k1, k2, p1, p2 = d
    x, y = q[..., 0], q[..., 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)


def _project(Hn: np.ndarray, q: np.ndarray) -> np.ndarray:
    w = Hn[2, 0] * q[..., 0] + Hn[2, 1] * q[..., 1] + Hn[2, 2]
    u = (Hn[0, 0] * q[..., 0] + Hn[0, 1] * q[..., 1] + Hn[0, 2]) / w
    v = (Hn[1, 0] * q[..., 0] + Hn[1, 1] * q[..., 1] + Hn[1, 2]) / w
    return np.stack([u, v], axis=-1)


def _model_map(Hn, d, q):
    return _project(Hn, q if d is None else _distort(q, d))


def _jacobian_sign(Hn, d, q) -> np.ndarray:
    """Sign of the map's Jacobian determinant at q (..., 2): det(H) / w^3 times det of D's."""
    qd = q if d is None else _distort(q, d)
    w = Hn[2, 0] * qd[..., 0] + Hn[2, 1] * qd[..., 1] + Hn[2, 2]
    sign = np.sign(np.linalg.det(Hn)) * np.sign(w) ** 3
    if d is not None:
        e = 1e-4
        dx = (_distort(q + [e, 0], d) - _distort(q - [e, 0], d))
        dy = (_distort(q + [0, e], d) - _distort(q - [0, e], d))
        sign = sign * np.sign(dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0])
    return sign


def _fit_models(cam, meas, wts, camera_size, noise, want):
    """Robust fits on the samples: {'homography': (Hn, None, cost), 'distortion': (Hn, d, cost)}."""
    import cv2
    from scipy.optimize import least_squares

    c, s, T = _normaliser(camera_size)
    q = (cam - c) / s
    thresh = max(1.0, 4 * noise)
    # RANSAC on a subsample for a start that ignores the grossly wrong decodes.
    step = max(1, len(q) // 5000)
    cv2.setRNGSeed(16)
    H0, _ = cv2.findHomography(q[::step].astype(np.float64), meas[::step].astype(np.float64), cv2.RANSAC,
                               ransacReprojThreshold=thresh, maxIters=2000, confidence=0.999)
    if H0 is None or not np.all(np.isfinite(H0)) or abs(H0[2, 2]) < 1e-12:
        raise ValueError("calibrate: no homography fits the decoded positions (cv2.findHomography found none)")
    H0 = H0 / H0[2, 2]
    sw = np.sqrt(wts)[:, None]
    f_scale = max(0.05, 2 * noise)
    tau2 = max(1.0, 5 * noise) ** 2

    def unpack(x):
        return np.append(x[:8], 1.0).reshape(3, 3), (x[8:12] if len(x) > 8 else None)

    def resid(x):
        Hn, d = unpack(x)
        return ((_model_map(Hn, d, q) - meas) * sw).ravel()

    out = {}
    x = least_squares(resid, H0.ravel()[:8], loss="huber", f_scale=f_scale, x_scale="jac", max_nfev=200).x
    for name, with_d in (("homography", False), ("distortion", True)):
        if with_d:
            if want not in ("auto", "distortion"):
                break
            x = least_squares(resid, np.concatenate([x[:8], np.zeros(4)]), loss="huber", f_scale=f_scale,
                              x_scale="jac", max_nfev=400).x
        Hn, d = unpack(x)
        r2 = ((_model_map(Hn, d, q) - meas) ** 2).sum(axis=1)
        out[name] = (Hn, d, float(np.sum(wts * np.minimum(r2, tau2)) / np.sum(wts)))
    return out


# --------------------------------------------------------------------------------------------
# The result


@dataclass
class Calibration:
    """A calibrated camera-to-light map and how well the data support it.

    Attributes
    ----------
    camera_size, light_size : (W, H)
    map : float32 (H_c, W_c, 2)
        The chosen model's light position (u, v) of each camera pixel centre; NaN where flagged.
    measured : float32 (H_c, W_c, 2)
        The decoded positions; NaN where not decodable (no light, saturated, inconsistent code).
    confidence : float32 (H_c, W_c)
        In [0, 1]: contrast, Gray-code margins and phase modulation combined; 0 where not decoded.
    residual : float32 (H_c, W_c)
        |measured - map| in light pixels; NaN where either is.
    homography : float64 (3, 3) or None
        Camera pixel coordinates to light coordinates; with distortion it acts on the undistorted
        camera position.
    distortion : dict or None
        ``k1, k2, p1, p2`` (radial, tangential) of the polynomial that takes the camera position,
        relative to ``center`` (c_x, c_y) = the camera centre and divided by ``scale`` =
        max(W_c, H_c) / 2, to its undistorted position ``q (1 + k1 r^2 + k2 r^4) + tangential``
        (the inverse direction of OpenCV's distortion).
    model : str
        "homography", "distortion" or "measured".
    rms : float
        Confidence-weighted RMS of ``residual`` over the pixels not flagged.
    flagged : bool (H_c, W_c)
        Pixels that see no light or whose model position is off the light plane.
    """

    camera_size: Tuple[int, int]
    light_size: Tuple[int, int]
    map: np.ndarray
    measured: np.ndarray
    confidence: np.ndarray
    residual: np.ndarray
    homography: Optional[np.ndarray]
    distortion: Optional[dict]
    model: str
    rms: float
    flagged: np.ndarray
    window: Optional[int] = None
    periods: Optional[Tuple[int, int]] = None
    frames: List[str] = field(default_factory=list)
    details: dict = field(default_factory=dict)

    def __repr__(self):
        return (f"Calibration(model={self.model!r}, camera_size={self.camera_size}, light_size={self.light_size}, "
                f"rms={self.rms:.4g}, flagged={self.flagged.mean():.1%})")

    def report(self) -> dict:
        """Summary as a JSON-ready dict: model, rms, residual median and 95th percentile, shares."""
        r = self.residual[np.isfinite(self.residual) & ~self.flagged]

        def num(x):
            return None if x is None or not np.isfinite(x) else float(x)

        return {
            "model": self.model,
            "rms": num(self.rms),
            "median_residual": num(np.median(r)) if r.size else None,
            "p95_residual": num(np.percentile(r, 95)) if r.size else None,
            "flagged_share": float(self.flagged.mean()),
            "decoded_share": float(np.isfinite(self.measured[..., 0]).mean()),
            "periods": None if self.periods is None else {"u": int(self.periods[0]), "v": int(self.periods[1])},
            "frames": list(self.frames),
            "camera_size": [int(v) for v in self.camera_size],
            "light_size": [int(v) for v in self.light_size],
            "window": self.window,
            "homography": None if self.homography is None else self.homography.tolist(),
            "distortion": self.distortion,
            **{k: (num(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.details.items()},
        }

    def save_report(self, directory) -> Dict[str, str]:
        """Write ``calibration.json``, ``map.exr`` and ``map.png`` into `directory`; returns their paths.

        ``map.exr`` (float) holds four channels, in order u, v, confidence, residual (NaN kept;
        the image writer names them R, G, B, A); ``map.png`` previews (u / W_l, v / H_l,
        confidence), black where flagged.
        """
        from .capture import write_image

        os.makedirs(directory, exist_ok=True)
        paths = {k: os.path.join(directory, f) for k, f in
                 (("json", "calibration.json"), ("exr", "map.exr"), ("png", "map.png"))}
        report = self.report()
        report["map_exr_channels"] = ["u", "v", "confidence", "residual"]
        with open(paths["json"], "w") as f:
            json.dump(report, f, indent=2)
        write_image(paths["exr"], np.dstack([self.map, self.confidence, self.residual]).astype(np.float32))
        W, H = self.light_size
        preview = np.dstack([self.map[..., 0] / W, self.map[..., 1] / H, self.confidence])
        write_image(paths["png"], np.nan_to_num(np.clip(preview, 0, 1), nan=0.0).astype(np.float32))
        return paths

    def geometry(self, window: Optional[int] = None, *, dense: Optional[bool] = None):
        """A ``vitrail.BandGeometry`` through this map.

        The homography itself when the model is a pure homography (``dense=None`` or False),
        else the dense map (``camera_to_light=``, NaN = flagged pixel). ``window`` defaults to
        the one given to :func:`calibrate`.
        """
        from . import BandGeometry

        window = self.window if window is None else window
        if window is None:
            raise ValueError("geometry: no window given (and none was given to calibrate)")
        kw = dict(camera_size=tuple(self.camera_size), light_size=tuple(self.light_size), window=int(window))
        if self.model == "homography" and self.homography is not None and not dense:
            return BandGeometry(**kw, homography=np.asarray(self.homography, np.float64))
        return BandGeometry(**kw, camera_to_light=np.ascontiguousarray(self.map, np.float32))


# --------------------------------------------------------------------------------------------
# Calibration from structured light


def _checks(sample: np.ndarray, layout: _Layout, level, min_contrast: float):
    """Global checks on a pixel sample (Q, n, C); raises ValueError naming frames. Returns
    (reference contrast, noise of a channel-summed frame, effective blur per axis in light pixels)."""
    names = layout.names
    Q = len(names)
    summed = sample.astype(np.float64).sum(axis=2)  # (Q, n)
    white, black = summed[0], summed[1]
    contrast = white - black

    if level is not None:
        # A few clipped pixels (a specular glint, a bright pane) are left undecoded; a frame
        # clipped over a large share of what the camera sees is refused, since the map would
        # come from what remains.
        seen = contrast > 0
        sat = [(names[q], float(np.any(sample[q][seen] >= level, axis=1).mean()) if seen.any() else 0.0)
               for q in range(Q)]
        sat = [x for x in sat if x[1] >= _MAX_SATURATED]
        if sat:
            raise ValueError(f"calibrate: frames saturated at {level:.6g} in at least {_MAX_SATURATED:.0%} of the "
                             f"pixels that see light: {_list_frames(sat)}; capture them with a shorter exposure "
                             f"(or pass saturation=float('inf') if {level:.6g} is the light's own level, "
                             f"as in a noiseless render)")

    # Linearity: a Gray frame plus its inverse is white + black; so is the mean of the N phase frames.
    tests = []  # (label, residual, its coefficient on white + black, frames summed)
    for axis in layout.axes:
        for _, f, inv in axis.gray:
            tests.append((f"'{names[f]}' + '{names[inv]}' != 'white' + 'black'",
                          summed[f] + summed[inv] - white - black, 1.0, 2))
        n = layout.steps
        tests.append((f"the sum of '{names[axis.phase[0]]}'..'{names[axis.phase[-1]]}' != {n}/2 ('white' + 'black')",
                      summed[list(axis.phase)].sum(axis=0) - n / 2 * (white + black), n / 2, n))
    # Noise of one channel-summed frame: the residuals are noise alone where the frames are right
    # (the smallest estimate, so one wrong pair does not inflate it).
    noise = min(1.4826 * np.median(np.abs(r - np.median(r))) / math.sqrt(nf + 2 * k * k) for _, r, k, nf in tests)

    ref = float(np.percentile(contrast, 99.5))
    if not ref > 0:
        darker = float((contrast < 0).mean())
        raise ValueError(f"calibrate: frame 'white' is no brighter than 'black' ({darker:.1%} of pixels darker): "
                         f"too dark, or white and black swapped")
    lit = (contrast >= min_contrast * ref) & (contrast >= 6 * math.sqrt(2) * noise)
    if lit.mean() < 0.05:
        darker = float((contrast < -6 * math.sqrt(2) * noise).mean())
        hint = f"; 'white' is darker than 'black' in {darker:.1%} of pixels: swapped?" if darker > 0.05 else ""
        raise ValueError(f"calibrate: too dark: frames 'white' - 'black' have contrast above min_contrast="
                         f"{min_contrast:g} of their robust maximum and the noise in only {lit.mean():.1%} of pixels{hint}")
    bad = []
    for label, r, k, nf in tests:
        tol = 0.2 * k * contrast[lit] + 5 * math.sqrt(nf + 2 * k * k) * noise
        share = float((np.abs(r[lit]) > tol).mean())
        if share > 0.1:
            bad.append(f"{label} in {share:.1%} of lit pixels")
    if bad:
        raise ValueError(f"calibrate: {'; '.join(bad)}: an inverse missing, frames out of order, or a non-linear "
                         f"camera response (observations must be scene-linear)")
    dec = _decode(sample[:, lit], layout)
    bright = contrast[lit] >= 0.25 * ref  # where noise cannot explain a disagreement
    for a, axis in enumerate(layout.axes):
        phase = f"'{names[axis.phase[0]]}'..'{names[axis.phase[-1]]}'"
        misfit = float((dec["phase_misfit"][bright, a] > 0.05).mean()) if bright.any() else 0.0
        if misfit > 0.2:
            raise ValueError(f"calibrate: the {axis.name} phase frames {phase} are no sinusoid shifted by 1/{layout.steps} "
                             f"period each in {misfit:.1%} of bright pixels: frames out of order?")
        share = float((dec["outside"][bright, a] > axis.period / 8).mean()) if bright.any() else 0.0
        if share > 0.1:
            raise ValueError(f"calibrate: the {axis.name} phase frames {phase} disagree with the Gray code "
                             f"('{axis.name}.gray*') in {share:.1%} of bright pixels: frames out of order?")
    # The sinusoid keeps exp(-2 pi^2 sigma^2 / p^2) of its amplitude through a Gaussian blur of sigma.
    mod = np.clip(np.median(dec["modulation"], axis=0), 1e-3, 0.999)
    blur = [axis.period / (math.pi * math.sqrt(2)) * math.sqrt(-math.log(m)) for axis, m in zip(layout.axes, mod)]
    return ref, noise, blur


def _local_noise(measured: np.ndarray) -> float:
    """Measurement noise of the decoded map, light pixels: robust second differences along rows and columns."""
    d = [measured[:, 2:] - 2 * measured[:, 1:-1] + measured[:, :-2],
         measured[2:] - 2 * measured[1:-1] + measured[:-2]]
    d = np.concatenate([x[np.isfinite(x)] for x in d])
    return float(1.4826 * np.median(np.abs(d)) / math.sqrt(6)) if d.size else 0.0


def _orientation_flips(measured: np.ndarray) -> Tuple[np.ndarray, int]:
    """Pixels (H, W) where the decoded map's orientation (sign of its Jacobian by central
    differences) is against the majority's, and how many pixels had one."""
    m = measured.astype(np.float64)
    dx = m[1:-1, 2:] - m[1:-1, :-2]
    dy = m[2:, 1:-1] - m[:-2, 1:-1]
    det = np.full(m.shape[:2], np.nan)
    det[1:-1, 1:-1] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    known = np.isfinite(det)
    if not known.any():
        return np.zeros(m.shape[:2], bool), 0
    major = np.sign(np.median(det[known])) or 1.0
    return known & (np.sign(np.nan_to_num(det)) != major), int(known.sum())


def calibrate(observed, patterns, *, window: Optional[int] = None, min_contrast: float = 0.02,
              saturation: Optional[float] = None, model: str = "auto",
              progress: Optional[Callable[[float], object]] = None) -> Calibration:
    """Decode and fit the camera-to-light map from photographs of :func:`calibration_patterns`.

    Parameters
    ----------
    observed : array (Q, H_c, W_c, C), or a stack source
        Scene-linear camera images of the Q frames (any C; the channels are combined weighted
        by each pixel's white - black, so coloured glass decodes as well as clear). A stack
        source (``frames``, ``size``, ``channels``, ``read(frame, x, y, w, h)``, e.g. a capture
        manifest's ``calibration_frames()``) is read a block of rows at a time, twice: memory
        stays at one block of every frame (16 MB) whatever the camera.
    patterns : array (Q, H_l, W_l, 1)
        The frames shown: ``calibration_patterns(light_size, period=..., steps=...)`` for some
        period and steps, which are read from the array.
    window : int, optional
        Stored as the default of :meth:`Calibration.geometry`.
    min_contrast : float
        Pixels whose white - black (channel sum) is below this share of its robust maximum
        (99.5th percentile), or below 6 times its noise, see no light: flagged.
    saturation : float, optional
        The camera's clipping level (values at or above it are saturated). None detects it: a
        plateau at the stack's maximum in >= 1 % of pixels. ``float('inf')`` disables it.
        A frame saturated in >= 25 % of the pixels that see light is refused; pixels saturated in
        any frame otherwise are not decoded (flagged; ``details["saturated_share"]``).
    model : "auto", "homography", "distortion" or "measured"
        "auto" takes homography + distortion only where it lowers the (truncated, weighted) mean
        squared residual of the homography by >= 20 % and by >= (0.05 light pixel)^2, so
        measurement noise alone never selects it. "measured" uses the decoded positions as the map.
    progress : callable(fraction), optional

    Returns
    -------
    Calibration

    Raises
    ------
    ValueError
        Naming the frames and the share of pixels: wrong frame count or shapes, NaN/inf, saturated
        frames, too dark, a Gray frame and its inverse (or the phase frames) that do not add up to
        white + black, phase frames that disagree with the Gray code; a fitted map that folds
        over or leaves the light plane in the region that sees light (naming the camera pixels).
    """
    if model not in ("auto", "homography", "distortion", "measured"):
        raise ValueError(f"model must be 'auto', 'homography', 'distortion' or 'measured', got {model!r}")
    report = progress if progress is not None else (lambda f: None)
    layout = _match_patterns(patterns)
    names = layout.names
    Q = len(names)
    if isinstance(observed, np.ndarray):
        Y = observed
    elif all(hasattr(observed, a) for a in ("frames", "size", "channels", "read")):
        Y = _StackRows(observed)  # a stack source: read row block by row block, never whole
    else:
        Y = np.asarray(observed)
    if Y.ndim != 4:
        raise ValueError(f"observed must be (Q, H_c, W_c, C), got shape {Y.shape}")
    if Y.shape[0] != Q:
        raise ValueError(f"observed has {Y.shape[0]} frames, the patterns {Q}: expected {Q} frames "
                         f"({', '.join(names)}), got {Y.shape[0]}")
    if not np.issubdtype(Y.dtype, np.number) or np.iscomplexobj(Y):
        raise ValueError(f"observed must be real numbers, got dtype {Y.dtype}")
    _, Hc, Wc, C = Y.shape
    if Hc < 3 or Wc < 3 or C < 1:
        raise ValueError(f"observed camera images must be at least 3 x 3 with a channel, got shape {Y.shape}")
    W_l, H_l = layout.light_size

    # Pass 1: non-finite values, the stack's maximum, and a pixel sample for the global checks.
    nonfinite = np.zeros(Q)
    top = -np.inf
    idx = np.unique(np.linspace(0, Hc * Wc - 1, min(Hc * Wc, _SAMPLE_PIXELS)).astype(np.int64))
    pieces = []
    for r0, r1 in _blocks(Hc, Wc * Q * C):
        blk = _rows(Y, r0, r1)
        fin = np.isfinite(blk)
        nonfinite += (~fin.all(axis=3)).sum(axis=(1, 2))
        if fin.any():
            top = max(top, float(blk[fin].max()))
        mine = idx[(idx >= r0 * Wc) & (idx < r1 * Wc)] - r0 * Wc
        pieces.append(blk.reshape(Q, -1, C)[:, mine])
        report(0.2 * r1 / Hc)
    if nonfinite.any():
        bad = [(names[q], nonfinite[q] / (Hc * Wc)) for q in range(Q) if nonfinite[q]]
        raise ValueError(f"calibrate: NaN or inf in frames {_list_frames(bad)}")
    sample = np.concatenate(pieces, axis=1)
    if saturation is None:
        at_top = np.any(sample >= top - 1e-6 * abs(top), axis=2)  # (Q, n)
        level = top if top > 0 and at_top.mean(axis=1).max() >= 0.01 else None
    else:
        level = float(saturation) if np.isfinite(saturation) else None
    ref, noise, blur = _checks(sample, layout, level, min_contrast)

    # Pass 2: decode every pixel, row block by row block.
    measured = np.full((Hc, Wc, 2), np.nan, np.float32)
    confidence = np.zeros((Hc, Wc), np.float32)
    lit = np.zeros((Hc, Wc), bool)
    saturated = np.zeros((Hc, Wc), bool)
    for r0, r1 in _blocks(Hc, Wc * Q * C):
        blk = _rows(Y, r0, r1).reshape(Q, -1, C)
        dec = _decode(blk, layout)
        con = dec["contrast"]
        ok = (con >= min_contrast * ref) & (con >= 6 * math.sqrt(2) * noise)
        lit[r0:r1] = ok.reshape(r1 - r0, Wc)
        good = ok & dec["consistent"].all(axis=1)
        if level is not None:
            clipped = np.any(blk >= level, axis=(0, 2))
            saturated[r0:r1] = (clipped & ok).reshape(r1 - r0, Wc)
            good &= ~clipped
        conf = (np.clip(con / ref / 0.25, 0, 1) * dec["gray"].prod(axis=1) * dec["phase"].prod(axis=1))
        pos = np.where(good[:, None], dec["pos"], np.nan)
        measured[r0:r1] = pos.reshape(r1 - r0, Wc, 2)
        confidence[r0:r1] = np.where(good, conf, 0).reshape(r1 - r0, Wc)
        report(0.2 + 0.6 * r1 / Hc)

    decoded = np.isfinite(measured[..., 0])
    details_saturated = float(saturated.sum() / max(1, lit.sum()))
    if decoded.sum() < 16:
        raise ValueError(f"calibrate: only {decoded.sum()} camera pixels could be decoded")
    flips, known = _orientation_flips(measured)
    if flips.sum() > 0.05 * known:
        raise ValueError(f"calibrate: the decoded map folds over (its orientation reverses) at {_ranges(flips)}, "
                         f"{flips.sum() / known:.1%} of the decoded pixels: the camera sees the plane mirrored or twice, "
                         f"or the phase frames ('u.phase*', 'v.phase*') are out of order")
    sigma = _local_noise(measured)
    details = {"noise": sigma, "blur_u": blur[0], "blur_v": blur[1],
               "decoded_lit_share": float(decoded.sum() / max(1, lit.sum())),
               "saturated_share": details_saturated}

    ys, xs = np.mgrid[0:Hc, 0:Wc]
    centres = np.stack([xs + 0.5, ys + 0.5], axis=-1)
    c, s, T = _normaliser((Wc, Hc))
    homography = distortion = None
    flagged = ~lit
    if model == "measured":
        chosen = "measured"
        mapped = measured.astype(np.float64)
        flagged = flagged | ~decoded
    else:
        # Near the plane's edge the blur kernel is cut off and the decoded positions lean inward:
        # fit only pixels at least two blur widths inside.
        mu, mv = 2 * blur[0] + 0.5, 2 * blur[1] + 0.5
        inner = ((measured[..., 0] >= mu) & (measured[..., 0] <= W_l - mu) &
                 (measured[..., 1] >= mv) & (measured[..., 1] <= H_l - mv))
        use = decoded & inner & (confidence >= 0.2)
        if use.sum() < 16:
            use = decoded & (confidence >= 0.2) if (decoded & (confidence >= 0.2)).sum() >= 16 else decoded
        pick = np.flatnonzero(use.ravel())
        pick = pick[np.unique(np.linspace(0, len(pick) - 1, min(len(pick), _FIT_PIXELS)).astype(np.int64))]
        fits = _fit_models(centres.reshape(-1, 2)[pick], measured.reshape(-1, 2)[pick].astype(np.float64),
                           confidence.ravel()[pick].astype(np.float64) + 1e-3, (Wc, Hc), sigma, model)
        e_h = fits["homography"][2]
        details["mean_square_homography"] = e_h
        chosen = "homography"
        if "distortion" in fits:
            e_d = fits["distortion"][2]
            details["mean_square_distortion"] = e_d
            if model == "distortion" or (e_d <= 0.8 * e_h and e_h - e_d >= 0.05 ** 2):
                chosen = "distortion"
        Hn, d, _ = fits[chosen]
        q = (centres - c) / s
        mapped = _model_map(Hn, d, q)
        Hp = Hn @ T
        homography = Hp / Hp[2, 2]
        if d is not None:
            distortion = {"k1": float(d[0]), "k2": float(d[1]), "p1": float(d[2]), "p2": float(d[3]),
                          "center": [float(c[0]), float(c[1])], "scale": float(s)}
        # A map that folds over in the region that sees light is refused; outside it, the far side
        # of a fold (beyond a homography's horizon) sees nothing of the plane and is flagged.
        sign = _jacobian_sign(Hn, d, q)
        major = np.sign(np.median(sign[decoded])) or 1.0
        folded = sign != major
        if np.any(folded & decoded):
            raise ValueError(f"calibrate: the fitted {chosen} map folds over (its Jacobian changes sign) at "
                             f"{_ranges(folded & decoded)}, where the camera sees light")
        margin = max(layout.periods) / 2
        far = ((mapped[..., 0] < -margin) | (mapped[..., 0] >= W_l + margin) |
               (mapped[..., 1] < -margin) | (mapped[..., 1] >= H_l + margin))
        sure = decoded & (confidence >= 0.5)
        if sure.any() and (far & sure).sum() > 0.01 * sure.sum():
            raise ValueError(f"calibrate: the fitted {chosen} map leaves the light plane by more than {margin:g} "
                             f"light pixels at {_ranges(far & sure)}, which decode onto it")
        flagged = flagged | folded | ~np.all(np.isfinite(mapped), axis=-1)
    off = ~((mapped[..., 0] >= 0) & (mapped[..., 0] < W_l) & (mapped[..., 1] >= 0) & (mapped[..., 1] < H_l))
    flagged = flagged | off
    report(0.95)

    mapped = np.where(flagged[..., None], np.nan, mapped).astype(np.float32)
    residual = np.linalg.norm(measured.astype(np.float64) - mapped, axis=-1).astype(np.float32)
    ok = np.isfinite(residual)
    wsum = confidence[ok].astype(np.float64).sum()
    rms = float(np.sqrt(np.sum(confidence[ok] * residual[ok].astype(np.float64) ** 2) / wsum)) if wsum > 0 else float("nan")
    details.update({"steps": layout.steps, "saturation": level, "contrast_reference": ref})
    report(1.0)
    return Calibration(camera_size=(Wc, Hc), light_size=(W_l, H_l), map=mapped, measured=measured,
                       confidence=confidence, residual=residual, homography=homography, distortion=distortion,
                       model=chosen, rms=rms, flagged=flagged, window=window, periods=layout.periods,
                       frames=list(names), details=details)


# --------------------------------------------------------------------------------------------
# Calibration from marked points


def calibrate_from_points(camera_points, light_points, *, camera_size, light_size,
                          window: Optional[int] = None) -> Calibration:
    """A homography from >= 4 marked correspondences (``cv2.findHomography``, least squares).

    camera_points (n, 2) are camera positions (x, y) in camera pixels (a pixel's centre is at
    +0.5); light_points (n, 2) light positions (u, v). The map is the homography at every camera
    pixel centre; ``measured`` is NaN and ``confidence`` 0 (nothing was decoded); ``rms`` is the
    reprojection RMS at the points. Refused: fewer than 4 points, non-finite ones, points in no
    general position (collinear, or the homography not determined), a map that folds over
    within the points' hull.
    """
    import cv2

    cam = np.asarray(camera_points, np.float64)
    lig = np.asarray(light_points, np.float64)
    if cam.ndim != 2 or cam.shape[1] != 2 or lig.shape != cam.shape:
        raise ValueError(f"camera_points and light_points must both be (n, 2), got {cam.shape} and {lig.shape}")
    if len(cam) < 4:
        raise ValueError(f"calibrate_from_points needs at least 4 correspondences, got {len(cam)}")
    if not (np.all(np.isfinite(cam)) and np.all(np.isfinite(lig))):
        raise ValueError("calibrate_from_points: NaN or inf in the points")
    Wc, Hc = (int(v) for v in camera_size)
    W_l, H_l = (int(v) for v in light_size)
    off = np.flatnonzero((lig[:, 0] < 0) | (lig[:, 0] > W_l) | (lig[:, 1] < 0) | (lig[:, 1] > H_l))
    if off.size:
        raise ValueError(f"calibrate_from_points: light points {off.tolist()} leave the light plane "
                         f"[0, {W_l}] x [0, {H_l}]")
    # Determined iff the DLT system (Hartley-normalised) has a one-dimensional null space.
    def normalise(p):
        m = p.mean(axis=0)
        d = np.sqrt(((p - m) ** 2).sum(axis=1)).mean()
        return (p - m) / (d if d > 0 else 1.0)
    a, b = normalise(cam), normalise(lig)
    A = np.zeros((2 * len(a), 9))
    for k, ((x, y), (u, v)) in enumerate(zip(a, b)):
        A[2 * k] = [x, y, 1, 0, 0, 0, -u * x, -u * y, -u]
        A[2 * k + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y, -v]
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[7] < 1e-8 * sv[0]:  # rank 8: a one-dimensional null space
        raise ValueError("calibrate_from_points: the points are degenerate (collinear, repeated, or three of "
                         "four on a line): the homography is not determined")
    Hm, _ = cv2.findHomography(cam, lig, 0)
    if Hm is None or not np.all(np.isfinite(Hm)) or abs(np.linalg.det(Hm)) < 1e-12 * np.abs(Hm).max() ** 3:
        raise ValueError("calibrate_from_points: the points are degenerate: no invertible homography fits them")
    Hm = Hm / Hm[2, 2]
    ys, xs = np.mgrid[0:Hc, 0:Wc]
    centres = np.stack([xs + 0.5, ys + 0.5], axis=-1)
    mapped = _project(Hm, centres)
    sign = _jacobian_sign(Hm, None, centres)
    psign = _jacobian_sign(Hm, None, cam)
    if np.any(psign != psign[0]):
        raise ValueError("calibrate_from_points: the homography folds over between the marked points "
                         "(its horizon crosses them): check the correspondences' order")
    flagged = (sign != psign[0]) | ~((mapped[..., 0] >= 0) & (mapped[..., 0] < W_l) &
                                     (mapped[..., 1] >= 0) & (mapped[..., 1] < H_l))
    mapped = np.where(flagged[..., None], np.nan, mapped).astype(np.float32)
    reproj = np.linalg.norm(_project(Hm, cam) - lig, axis=1)
    nan2 = np.full((Hc, Wc, 2), np.nan, np.float32)
    return Calibration(camera_size=(Wc, Hc), light_size=(W_l, H_l), map=mapped, measured=nan2,
                       confidence=np.zeros((Hc, Wc), np.float32), residual=np.full((Hc, Wc), np.nan, np.float32),
                       homography=Hm, distortion=None, model="homography", rms=float(np.sqrt(np.mean(reproj ** 2))),
                       flagged=flagged, window=window, periods=None, frames=[],
                       details={"points": int(len(cam)), "max_point_error": float(reproj.max())})
