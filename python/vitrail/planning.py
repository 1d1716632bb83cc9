"""Capture planning from the illuminations alone: what each window's light resolves, the relit
error to expect under lights the capture never shows, which frames to keep, and how many more
days of sky a target needs.

>>> plan = vitrail.plan_capture(L, geometry, dictionary, target_db=20, frame_days=days)
>>> print(plan.format())

The expected error is that of the best *linear* estimate of each window's row of T under a
prior, given the frames and a noise level (no observation is needed): the row is modelled as a
random vector whose second moment is the dictionary's, M = DᵀD / K (unit-mass atoms; without a
dictionary M = I/ν, what the frames alone determine). For frames A (ν × P) and noise σ² the
estimate's error covariance is E = M − M A (Aᵀ M A + σ² I)⁻¹ Aᵀ M, and a test light ℓ relights
with expected SNR ℓᵀMℓ / (ℓᵀEℓ + r Σ_i M_ii ℓ_i²), where r is the dictionary's own
representation error (its metadata ``snr_db``): the floor no amount of light lifts. σ² is
``noise``² times the mean signal power a frame gives. Eq. (10)'s sparse prior is stronger than
this linear one under a few zero-mean patterns (measured: up to 8 dB better) and the two agree
within 1–4 dB under skies, in the same order (docs/decisions.md, "Capture planning").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

__all__ = ["CapturePlan", "WindowPlan", "plan_capture", "TEST_LIGHTS"]

#: The built-in test lights, in window coordinates (every sampled window sees the same pattern).
TEST_LIGHTS = ("floodlight", "checkerboard", "line")

# Eigenvalues of a window's Gram at or above this fraction of the largest count as resolved: a 1 %
# noise floor on amplitudes (as recovery/windows.h's resolvedDirections).
_RESOLVED_FLOOR = 1e-4


@dataclass
class WindowPlan:
    """One sampled window (centred on light pixel ``anchor`` = (x, y))."""

    anchor: tuple
    resolved: int                     #: directions of light resolved above a 1 % noise floor
    uniform_seen: float               #: share of uniform light resolved (recovery/windows.h)
    expected_db: Dict[str, float]     #: expected relit SNR per test light


@dataclass
class CapturePlan:
    """What `plan_capture` found. ``expected_db`` aggregates the sampled windows (Σ signal /
    Σ error); ``keep`` lists frames in the order a greedy choice takes them, until every test
    light is within ``tolerance_db`` of what all frames give; ``curve`` is the expected SNR as
    the capture grows (by day with ``frame_days``, else by quarters of the capture)."""

    frames: int
    window: int
    noise: float
    prior: str
    resolved: int                               #: median over the sampled windows
    min_uniform_seen: float
    expected_db: Dict[str, float]
    floor_db: Dict[str, float]                  #: the dictionary's representation floor per light
    windows: List[WindowPlan]
    keep: List[int]
    keep_expected_db: Dict[str, float]
    curve: List[dict] = field(default_factory=list)
    unit: str = "days"
    target_db: Optional[float] = None
    target_light: str = "checkerboard"
    met: Optional[bool] = None
    more_for_target: Optional[float] = None     #: further units (days or captures) the trend needs
    verdict: str = ""

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["windows"] = [w.__dict__ for w in self.windows]
        return d

    def format(self) -> str:
        lights = list(self.expected_db)
        lines = [f"capture plan: {self.frames} frame(s), window {self.window}, noise {self.noise:g}, prior {self.prior}",
                 f"  resolved directions per window: {self.resolved} of {self.window ** 2} (median of "
                 f"{len(self.windows)} windows); uniform light seen >= {self.min_uniform_seen:.2f}",
                 "  expected relit SNR: " + ", ".join(f"{k} {self.expected_db[k]:.1f} dB" for k in lights)]
        if any(np.isfinite(v) for v in self.floor_db.values()):
            lines.append("  dictionary floor:   " + ", ".join(f"{k} {self.floor_db[k]:.1f} dB" for k in lights))
        lines.append(f"  keep {len(self.keep)} of {self.frames} frame(s) for within 0.1 dB: "
                     + _ranges(sorted(self.keep)))
        for point in self.curve:
            lines.append(f"  after {point['label']}: {point['frames']} frame(s), " +
                         ", ".join(f"{k} {point['expected_db'][k]:.1f} dB" for k in lights))
        if self.verdict:
            lines.append("  " + self.verdict)
        return "\n".join(lines)


def _ranges(values: Sequence[int]) -> str:
    out, start = [], None
    for i, v in enumerate(values):
        if start is None:
            start = v
        if i + 1 == len(values) or values[i + 1] != v + 1:
            out.append(str(start) if start == v else f"{start}-{v}")
            start = None
    return ",".join(out) if out else "(none)"


def _window_lights(w: int) -> Dict[str, np.ndarray]:
    i, j = np.mgrid[0:w, 0:w]
    return {"floodlight": np.ones(w * w),
            "checkerboard": (((i // 2) + (j // 2)) % 2).astype(float).ravel(),
            "line": (j == w // 2).astype(float).ravel()}


def _cut(plane: np.ndarray, ax: int, ay: int, w: int) -> np.ndarray:
    """The w × w window of `plane` (..., H, W) centred on (ax, ay), flattened; outside cells 0."""
    h = w // 2
    H, W = plane.shape[-2:]
    out = np.zeros(plane.shape[:-2] + (w, w))
    y0, y1, x0, x1 = max(0, ay - h), min(H, ay + h + 1), max(0, ax - h), min(W, ax + h + 1)
    out[..., y0 - (ay - h):y1 - (ay - h), x0 - (ax - h):x1 - (ax - h)] = plane[..., y0:y1, x0:x1]
    return out.reshape(plane.shape[:-2] + (w * w,))


class _Window:
    """One window's frames and the running error covariance of its estimate."""

    def __init__(self, A: np.ndarray, M: np.ndarray, noise: float):
        self.A = A                                         # ν × P
        power = np.einsum("ip,ij,jp->p", A, M, A)          # signal power each frame gives
        self.sigma2 = max(noise ** 2 * float(power.mean()), 1e-300)
        self.E = M.copy()

    def error_with(self, frames: np.ndarray, M: np.ndarray) -> np.ndarray:
        A = self.A[:, frames]
        if A.shape[1] == 0:
            return M.copy()
        MA = M @ A
        K = A.T @ MA + self.sigma2 * np.eye(A.shape[1])
        return M - MA @ np.linalg.solve(K, MA.T)


def plan_capture(L, geometry, dictionary=None, *, noise: float = 0.01, lights=None, target_db: Optional[float] = None,
                 target_light: str = "checkerboard", frame_days=None, windows: int = 36,
                 tolerance_db: float = 0.1) -> CapturePlan:
    """Plans a capture from its illuminations alone (see the module comment for the model).

    Parameters
    ----------
    L : array (P, H_l, W_l[, C])
        The illuminations, in time order; colour is averaged (the plan is about directions).
    geometry : BandGeometry
        Its window and light-plane size.
    dictionary : Dictionary, optional
        The material's atoms: the prior (and its representation floor). Without one the plan
        says what the frames alone determine (eq. 7's view).
    noise : float
        Noise standard deviation relative to a frame's typical observation (0.01: 1 %).
    lights : dict name -> array (H_l, W_l), optional
        Test lights besides the built-in ``TEST_LIGHTS`` (floodlight, a checkerboard of 2-pixel
        squares and a one-pixel line, in every window).
    target_db, target_light
        A relit SNR to reach under ``target_light``: the plan says whether the capture meets it
        and, from the growth of the expected SNR, how many more days (or captures like this one)
        would.
    frame_days : array (P,) of day labels, optional
        Which day each frame is from (any sortable labels): the curve then grows by day.
    windows : int
        About this many windows are sampled, on a grid over the light plane's interior.
    tolerance_db : float
        The kept frames give every test light within this of all frames.

    Returns
    -------
    CapturePlan
    """
    # Every product here is a window's (81 × 138): one BLAS thread each is fastest, and threaded
    # BLAS on a busy machine spins (measured: 1.5 s against 31 s with the other core loaded).
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: only the speed depends on it
        return _plan(L, geometry, dictionary, noise, lights, target_db, target_light, frame_days, windows, tolerance_db)
    with threadpool_limits(1, user_api="blas"):
        return _plan(L, geometry, dictionary, noise, lights, target_db, target_light, frame_days, windows, tolerance_db)


def _plan(L, geometry, dictionary, noise, lights, target_db, target_light, frame_days, windows,
          tolerance_db) -> CapturePlan:
    L = np.asarray(L, dtype=np.float64)
    if L.ndim == 4:
        L = L.mean(axis=3)
    if L.ndim != 3:
        raise ValueError(f"plan_capture: illuminations must be (P, H, W[, C]), got shape {L.shape}")
    P, H, W = L.shape
    lw, lh = (int(v) for v in geometry.light_size)
    if (W, H) != (lw, lh):
        raise ValueError(f"plan_capture: illuminations are {W}x{H} (W x H) but the geometry's light plane is {lw}x{lh}")
    if P < 1:
        raise ValueError("plan_capture: no illumination frame (P = 0)")
    if not np.isfinite(L).all():
        p = int(np.argwhere(~np.isfinite(L))[0][0])
        raise ValueError(f"plan_capture: illumination frame {p} holds a non-finite value")
    if not (noise > 0 and math.isfinite(noise)):
        raise ValueError(f"plan_capture: noise must be a positive number, got {noise}")
    if frame_days is not None:
        frame_days = np.asarray(frame_days)
        if frame_days.shape != (P,):
            raise ValueError(f"plan_capture: frame_days has shape {frame_days.shape}, expected ({P},): one label per frame")
    w = int(geometry.window)
    nu = w * w

    # The prior's second moment and representation floor.
    if dictionary is not None:
        if int(dictionary.window) != w:
            raise ValueError(f"plan_capture: the dictionary's atoms are {dictionary.window}x{dictionary.window} but the "
                             f"geometry's window is {w}")
        D = np.asarray(dictionary.atoms, dtype=np.float64).reshape(int(dictionary.size), nu)
        M = D.T @ D / len(D)
        snr = dictionary.metadata.get("snr_db")
        r = 10 ** (-float(snr) / 10) if snr is not None and math.isfinite(float(snr)) else 0.0
        prior = f"dictionary ({len(D)} atoms" + (f", {float(snr):.1f} dB representation)" if r > 0 else ")")
    else:
        M, r, prior = np.eye(nu) / nu, 0.0, "flat (no dictionary)"

    test = _window_lights(w)
    extra = {}
    for name, img in (lights or {}).items():
        img = np.asarray(img, dtype=np.float64)
        if img.ndim == 3:
            img = img.mean(axis=2)
        if img.shape != (H, W):
            raise ValueError(f"plan_capture: test light {name!r} has shape {img.shape}, expected ({H}, {W}): the "
                             f"light plane is {W}x{H}")
        extra[name] = img
    names = list(test) + list(extra)
    if target_db is not None and target_light not in names:
        raise ValueError(f"plan_capture: target_light {target_light!r} is not a test light ({', '.join(names)})")

    # Sample windows on a grid over the interior (edge windows have off-plane cells).
    h = w // 2
    side = max(1, int(round(math.sqrt(windows))))
    xs = np.unique(np.linspace(min(h, W - 1), max(W - 1 - h, min(h, W - 1)), side).round().astype(int))
    ys = np.unique(np.linspace(min(h, H - 1), max(H - 1 - h, min(h, H - 1)), side).round().astype(int))
    sampled = []
    for ay in ys:
        for ax in xs:
            A = _cut(L, int(ax), int(ay), w).T                       # ν × P
            ls = {k: v for k, v in test.items()}
            ls.update({k: _cut(v, int(ax), int(ay), w) for k, v in extra.items()})
            sampled.append(((int(ax), int(ay)), _Window(A, M, noise), ls))

    diagM = np.diag(M)

    def scores(errors):
        """Σ signal and Σ error per light over the sampled windows, for error covariances `errors`."""
        sig = dict.fromkeys(names, 0.0)
        err = dict.fromkeys(names, 0.0)
        for (_, _, ls), E in zip(sampled, errors):
            for k, l in ls.items():
                sig[k] += l @ M @ l
                err[k] += l @ E @ l + r * (diagM @ (l * l))
        return sig, err

    def to_db(sig, err):
        return {k: float(10 * np.log10(sig[k] / err[k])) if err[k] > 0 and sig[k] > 0 else float("inf") for k in names}

    everything = np.arange(P)
    errors_all = [win.error_with(everything, M) for _, win, _ in sampled]
    expected = to_db(*scores(errors_all))
    floor_sig, floor_err = scores([np.zeros_like(M)] * len(sampled))
    floor = to_db(floor_sig, floor_err)

    per_window = []
    for ((ax, ay), win, ls), E in zip(sampled, errors_all):
        G = win.A @ win.A.T
        ev = np.linalg.eigvalsh(G)
        resolved = int((ev >= _RESOLVED_FLOOR * ev.max()).sum()) if ev.max() > 0 else 0
        lam = _RESOLVED_FLOOR * np.trace(G)
        ones = np.ones(nu)
        seen = 1 - lam * ones @ np.linalg.solve(G + lam * np.eye(nu), ones) / nu if lam > 0 else 0.0
        db = {k: float(10 * np.log10((l @ M @ l) / (l @ E @ l + r * (diagM @ (l * l))))) for k, l in ls.items()}
        per_window.append(WindowPlan((ax, ay), resolved, float(np.clip(seen, 0, 1)), db))

    keep = _greedy_keep(sampled, M, names, expected, tolerance_db, P, scores, to_db)
    keep_db = to_db(*scores([win.error_with(np.array(sorted(keep), dtype=int), M) for _, win, _ in sampled]))

    # The capture as it grows: by day, or by quarters.
    curve, unit = [], "days"
    if frame_days is not None:
        days = sorted(set(frame_days.tolist()))
        steps = [(f"day {i + 1} ({d})", np.flatnonzero(np.isin(frame_days, days[:i + 1])), i + 1.0)
                 for i, d in enumerate(days)]
    else:
        unit = "captures"
        steps = [(f"{q}/4 of the capture", np.arange(max(1, round(P * q / 4))), q / 4) for q in (1, 2, 3, 4)]
    for label, frames, amount in steps:
        db = to_db(*scores([win.error_with(frames, M) for _, win, _ in sampled]))
        curve.append({"label": label, "frames": int(len(frames)), "amount": amount, "expected_db": db})

    plan = CapturePlan(frames=P, window=w, noise=noise, prior=prior,
                       resolved=int(np.median([p.resolved for p in per_window])),
                       min_uniform_seen=float(min(p.uniform_seen for p in per_window)), expected_db=expected,
                       floor_db=floor, windows=per_window, keep=keep, keep_expected_db=keep_db, curve=curve, unit=unit,
                       target_db=target_db, target_light=target_light)
    if target_db is not None:
        _judge_target(plan)
    return plan


def _greedy_keep(sampled, M, names, expected, tolerance_db, P, scores, to_db) -> List[int]:
    """Frames in the order that most lowers the summed normalised error of every test light (a
    rank-one update per frame, all windows at once), until all are within `tolerance_db` of all
    frames."""
    A = np.stack([win.A for _, win, _ in sampled])                     # n × ν × P
    sigma2 = np.array([win.sigma2 for _, win, _ in sampled])[:, None]  # n × 1
    E = np.repeat(M[None], len(sampled), axis=0)                      # n × ν × ν
    sig, _ = scores(list(E))
    # Test lights per window, each weighted by 1 / its total signal: n × ν × lights.
    Lw = np.stack([np.stack([ls[k] / sig[k] ** 0.5 for k in names], axis=1) for _, _, ls in sampled])
    chosen: List[int] = []
    left = np.ones(P, dtype=bool)
    while left.any():
        EA = E @ A                                                     # n × ν × P
        denom = np.einsum("nip,nip->np", A, EA) + sigma2               # n × P
        num = np.einsum("nik,nip->nkp", Lw, EA) ** 2                   # n × lights × P
        gain = (num.sum(axis=1) / denom).sum(axis=0)
        gain[~left] = -np.inf
        p = int(np.argmax(gain))
        chosen.append(p)
        left[p] = False
        Ea = EA[:, :, p]                                               # n × ν
        E -= Ea[:, :, None] * Ea[:, None, :] / denom[:, p][:, None, None]
        now = to_db(*scores(list(E)))
        if all(now[k] >= expected[k] - tolerance_db for k in names):
            break
    return chosen


def _judge_target(plan: CapturePlan) -> None:
    k, target = plan.target_light, plan.target_db
    have = plan.expected_db[k]
    if plan.floor_db[k] <= target:
        plan.met = False
        plan.verdict = (f"target {target:g} dB under {k} is at or above the dictionary's floor ({plan.floor_db[k]:.1f} dB): "
                        "no capture reaches it; learn a finer dictionary")
        return
    if have >= target:
        plan.met = True
        first = next((c for c in plan.curve if c["expected_db"][k] >= target), None)
        plan.more_for_target = 0.0
        plan.verdict = f"target {target:g} dB under {k} met ({have:.1f} dB)" + (
            f", already after {first['label']}" if first is not None and first is not plan.curve[-1] else "")
        return
    plan.met = False
    pts = [(c["amount"], c["expected_db"][k]) for c in plan.curve if np.isfinite(c["expected_db"][k])]
    if len(pts) >= 2:
        x = np.log([a for a, _ in pts])
        y = np.array([v for _, v in pts])
        slope, intercept = np.polyfit(x, y, 1)
        if slope > 1e-3:
            # Expected SNR grows about linearly in log(capture); the floor caps it.
            need = float(np.exp((target - intercept) / slope))
            total = pts[-1][0]
            plan.more_for_target = max(0.0, need - total)
            plan.verdict = (f"target {target:g} dB under {k} not met ({have:.1f} dB); at its present growth "
                            f"({slope * math.log(2):.1f} dB per doubling) about {plan.more_for_target:.1f} more "
                            f"{plan.unit} like these would reach it")
            return
    plan.verdict = (f"target {target:g} dB under {k} not met ({have:.1f} dB), and more frames like these do not "
                    "raise it: capture other skies (hours, weather) or controlled patterns")
