"""The baselines the paper shows failing under natural light (Fig. 17), and the support
compactness that tells them from a compact recovery.

Fig. 17 recovers one light transport function from outdoor light with (a) l2 with
non-negativity — that is eq. (7), :func:`vitrail.recover_banded` — (b) l1-l2 with
non-negativity, :func:`recover_l1l2`, and (c) block sparsity with non-negativity,
:func:`recover_block_sparse`; only (d), the dictionary prior of eqs. (10)/(11)
(:func:`vitrail.recover_sparse`), keeps a compact support.
"""
from __future__ import annotations

import warnings as _warnings
from typing import NamedTuple, Optional

import numpy as _np

from . import _vitrail


def _warn_from(ltm, stacklevel: int = 3):
    from . import VitrailWarning  # defined in the package; imported late to avoid a cycle

    text = ltm.metadata.get("warning")
    if text:
        for line in str(text).splitlines():
            _warnings.warn(line, VitrailWarning, stacklevel=stacklevel)
    return ltm


def recover_l1l2(Y, L, geometry, lam: float = 0.05, *, lambda_rule: str = "relative", threads: int = 0,
                 tolerance: float = 1e-10, warm_start: bool = True, saturation="auto", progress=None):
    """Fig. 17(b), l1-l2 with non-negativity: per pixel and channel
    ``min 1/2 ||Y[n,:] - tau L_n||^2 + lam_n ||tau||_1`` s.t. ``tau >= 0``.

    On the non-negative orthant the l1 penalty is linear, so this is eq. (7)'s exact NNLS with
    ``L_n y`` shifted by ``-lam_n`` (KKT to ``tolerance``, ``ltm.metadata["max_kkt_violation"]``).

    Parameters
    ----------
    lam : float
        ``lambda_rule="relative"`` (default): a fraction in [0, 1] of ``lambda_max = max(0, max(L_n y))``,
        the smallest penalty that zeroes the pixel — scale-free, it follows each pixel's
        brightness and the light's energy; 0.05 by default. ``"fixed"``: the absolute penalty.
        scikit-learn's ``Lasso(positive=True, fit_intercept=False)`` solves the same problem
        at ``alpha = lam_n / P``.
    saturation : "auto", float or None
        As :func:`vitrail.recover_banded`: clipped observations are left out of their fit.

    Returns
    -------
    Ltm
        Banded; metadata ``method="l1l2-nonneg"``, ``lambda``, ``lambda_rule``, ``underdetermined``,
        ``solver_failures``, ``max_kkt_violation``, ``pixels_missing_frames``; warnings are also
        issued as :class:`vitrail.VitrailWarning`.
    """
    ltm = _vitrail.recover_l1l2(Y, L, geometry, lam=lam, lambda_rule=lambda_rule, threads=threads,
                                tolerance=tolerance, warm_start=warm_start, saturation=saturation,
                                progress=progress)
    return _warn_from(ltm)


def recover_block_sparse(Y, L, geometry, lam: float = 0.05, *, block: int = 3, lambda_rule: str = "relative",
                         threads: int = 0, tolerance: float = 1e-7, max_iterations: int = 20000,
                         warm_start: bool = True, saturation="auto", progress=None):
    """Fig. 17(c), block sparsity with non-negativity: the non-negative group lasso
    ``min 1/2 ||Y[n,:] - tau L_n||^2 + lam_n sum_g sqrt(|g|) ||tau_g||_2`` s.t. ``tau >= 0``, over
    ``block x block`` tiles of the window (from its top-left corner; edge tiles may be smaller).

    Solved by accelerated proximal gradient on the Gram with adaptive restart and a Newton polish
    on the support, until the KKT conditions hold to ``tolerance`` (relative); a solve that
    runs out of ``max_iterations`` keeps its feasible iterate and is counted in
    ``metadata["solver_failures"]`` with a :class:`vitrail.VitrailWarning`.

    ``lam``/``lambda_rule`` as :func:`recover_l1l2`, with
    ``lambda_max = max_g ||[L_n y]_g^+||_2 / sqrt(|g|)``; ``saturation`` as
    :func:`vitrail.recover_banded`.
    """
    ltm = _vitrail.recover_block_sparse(Y, L, geometry, lam=lam, lambda_rule=lambda_rule, block=block,
                                        threads=threads, tolerance=tolerance, max_iterations=max_iterations,
                                        warm_start=warm_start, saturation=saturation, progress=progress)
    return _warn_from(ltm)


class Compactness(NamedTuple):
    """Share of light transport energy off a compact support (0 = compact, 1 = none on it)."""

    mean: float                 #: mean share over the non-empty rows
    energy_weighted: float      #: energy outside / total energy, all rows together
    per_pixel: _np.ndarray      #: (H_c, W_c, C) share per row (0 for empty rows)
    rows: int                   #: pixel-channel rows measured
    empty_rows: int             #: rows left out of the mean (no energy; with a truth: no true support)
    threshold: float            #: the support threshold used

    def __repr__(self) -> str:
        return (f"Compactness(mean={self.mean:.4g}, energy_weighted={self.energy_weighted:.4g}, "
                f"rows={self.rows}, empty_rows={self.empty_rows}, threshold={self.threshold:g})")


def compactness(ltm, truth=None, *, threshold: float = 0.02, connectivity: int = 8,
                threads: int = 0) -> Compactness:
    """Support compactness of a recovered LTM (Fig. 17's failure mode, measured).

    For each pixel and channel, the share of the row's energy ``sum tau^2`` outside

    - its largest ``connectivity``-connected component of cells ``>= threshold x`` the row's peak
      (Algorithm 1's segmentation), when ``truth`` is None;
    - the true support — cells where ``truth`` is ``>= threshold x`` its row's peak — otherwise
      (windows may differ: the smaller is centred in the larger, as :func:`vitrail.snr` does).

    Coded LTMs are decoded first; colour-coupled rows pool their three slots. Rows with no
    energy count as empty: share 0, left out of ``mean`` and counted in ``empty_rows``. Against
    a truth, rows whose true row is all zero (leads) have no support: their energy is all outside
    (share 1 in ``per_pixel``, counted in ``energy_weighted``) but they are left out of ``mean``
    (and counted in ``empty_rows``).
    """
    d = _vitrail.compactness(ltm, truth, threshold=threshold, connectivity=connectivity, threads=threads)
    return Compactness(mean=d["mean"], energy_weighted=d["energy_weighted"], per_pixel=d["per_pixel"],
                       rows=d["rows"], empty_rows=d["empty_rows"], threshold=d["threshold"])


__all__ = ["Compactness", "compactness", "recover_block_sparse", "recover_l1l2"]
