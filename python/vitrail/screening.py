"""Frame screening before a recovery under natural light (the paper discarded 42 of 180 pairs).

>>> import vitrail, vitrail.simulate as sim
>>> L, info = sim.natural_illumination((32, 32), 60, night_frames=[3], sun_behind_frames=[7])  # doctest: +SKIP
>>> report = vitrail.screen_frames(L)                                                          # doctest: +SKIP
>>> report.rejected                                  # doctest: +SKIP
{3: 'dark', 7: 'sun_behind'}
>>> L_kept, Y_kept = report.apply(L, Y)              # doctest: +SKIP

The rules (``vitrail/recovery/screening.h``): a frame is "dark" when its mean luminance is below
``dark_fraction`` of the ensemble's median frame (night); "saturated" when more than
``max_saturated`` of its values reach a clip level (``light_clip`` for L, ``observation_clip``
for Y); "sun_behind" when its brightest pixel exceeds ``max_peak_to_mean`` times its mean
luminance (the sun's disc: a directional outlier the banded model does not describe);
"duplicate" (only with ``duplicate_tolerance`` > 0) when its brightness-normalised image is that
close (relative RMS) to an earlier kept frame. ``override`` has the last word.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional

import numpy as _np

from . import _vitrail


@dataclass
class ScreeningReport:
    """What :func:`screen_frames` decided.

    Attributes
    ----------
    frames : list of dict
        Per frame: ``index, keep, reason, brightness, observation_brightness, saturation,
        observation_saturation, peak_to_mean, peak_score`` (robust z of log peak-to-mean),
        ``duplicate_of, duplicate_distance``.
    kept : list of int
    rejected : dict int -> str
        Rejected frame -> reason.
    median_luminance : float
        Median frame luminance of L (the "dark" reference).
    """

    frames: List[dict]
    kept: List[int]
    rejected: Dict[int, str]
    median_luminance: float
    options: dict = field(default_factory=dict)

    def apply(self, L, Y=None):
        """The kept frames of ``L`` (and of ``Y`` if given): ``L_kept`` or ``(L_kept, Y_kept)``."""
        idx = _np.asarray(self.kept, dtype=_np.int64)
        Lk = _np.ascontiguousarray(_np.asarray(L)[idx])
        if Y is None:
            return Lk
        return Lk, _np.ascontiguousarray(_np.asarray(Y)[idx])

    def summary(self) -> str:
        """One line per rejected frame, then the totals."""
        lines = [f"frame {i}: {why} (brightness {self.frames[i]['brightness']:.3g}, "
                 f"peak/mean {self.frames[i]['peak_to_mean']:.3g}, saturated {self.frames[i]['saturation']:.3g})"
                 for i, why in sorted(self.rejected.items())]
        lines.append(f"kept {len(self.kept)} of {len(self.frames)} frames, rejected {len(self.rejected)}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"ScreeningReport(kept={len(self.kept)}, rejected={dict(sorted(self.rejected.items()))})")


def screen_frames(L, Y=None, *, override: Optional[Mapping[int, bool]] = None, dark_fraction: float = 0.05,
                  light_clip: Optional[float] = None, observation_clip: Optional[float] = None,
                  max_saturated: float = 1e-3, max_peak_to_mean: float = 25.0,
                  duplicate_tolerance: Optional[float] = None) -> ScreeningReport:
    """Screens an illumination ensemble (and its observations) for frames that would poison a
    recovery: night, saturation, the sun directly behind the window, optional near-duplicates.

    Parameters
    ----------
    L : array (P, H_l, W_l, C)
    Y : array (P, H_c, W_c, C), optional
        Observations paired with L: screened for darkness and saturation too (non-finite
        observations are ignored).
    override : mapping frame -> bool, optional
        The user's word: True keeps a frame whatever its scores, False rejects it.
    dark_fraction, light_clip, observation_clip, max_saturated, max_peak_to_mean, duplicate_tolerance
        Thresholds (see the module docstring); a clip or tolerance of None skips that test.
    """
    keep, reject = [], []
    for k, v in dict(override or {}).items():
        (keep if bool(v) else reject).append(int(k))
    frames, kept, rejected, med = _vitrail.screen_frames(
        L, Y, dark_fraction=float(dark_fraction), light_clip=float(light_clip or 0.0),
        observation_clip=float(observation_clip or 0.0), max_saturated=float(max_saturated),
        max_peak_to_mean=float(max_peak_to_mean), duplicate_tolerance=float(duplicate_tolerance or 0.0),
        keep=keep, reject=reject)
    opts = dict(dark_fraction=dark_fraction, light_clip=light_clip, observation_clip=observation_clip,
                max_saturated=max_saturated, max_peak_to_mean=max_peak_to_mean,
                duplicate_tolerance=duplicate_tolerance, override=dict(override or {}))
    return ScreeningReport(frames=frames, kept=list(kept), rejected={i: frames[i]["reason"] for i in rejected},
                           median_luminance=float(med), options=opts)


__all__ = ["ScreeningReport", "screen_frames"]
