"""VITRAIL: digitise stained-glass windows and relight them under any sky.

The native core (``vitrail._vitrail``, C++ with Eigen) does the work; this package re-exports
it with Python conventions. Arrays are float32, C-contiguous: observations ``(P, H_c, W_c, C)``,
illuminations ``(P, H_l, W_l, C)``, images ``(H, W, C)``; row 0 is the top of the image.

>>> import vitrail
>>> g = vitrail.BandGeometry(camera_size=(128, 128), light_size=(64, 64), window=9)
>>> ltm = vitrail.recover_banded(Y, L, g)            # doctest: +SKIP
>>> y = ltm.relight(light)                           # doctest: +SKIP
"""
from __future__ import annotations

import os as _os
import warnings as _warnings

# Idle OpenMP threads sleep instead of spinning: the parallel loops here are coarse, and
# spinning threads starve everything else on a busy machine or inside Blender (measured:
# a learning run took 13.1 s spinning, 7.3 s passive, on a loaded 2-core machine).
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ._native import load as _load_native  # noqa: E402

_vitrail = _load_native(__name__)  # the build for this CPU, registered as vitrail._vitrail
from ._vitrail import (  # noqa: F401  (re-exported API)
    BandGeometry,
    Cancelled,
    Coupling,
    Error,
    FormatError,
    IoError,
    Ltm,
    psnr,
    nnls,
    nnls_gram,
    pack_rgba,
    relight,
    snr,
)
from ._vitrail import (  # noqa: F401  (dictionary learning, Algorithm 1)
    Dictionary,
    lasso_homotopy,
    learn_dictionary,
    load_dictionary,
    save_dictionary,
    training_set,
)
from ._vitrail import (  # noqa: F401  (colour management through OCIO)
    ColorConfig,
    ColorProcessor,
    convert_color_space,
    to_display,
)
from ._renamed import renamed_function as _renamed_function  # noqa: E402

convert_colorspace = _renamed_function(convert_color_space, "convert_colorspace")  # the old spelling (deprecated)
from ._vitrail import (  # noqa: F401  (the l1-ball solver of eqs. 10-12 and its penalised form)
    L1BallSolver,
    factored_gram,
    l1ball,
    l1ball_factored,
    l1ball_gram,
    nn_lasso,
    nn_lasso_gram,
)
from . import simulate  # noqa: F401,E402  (procedural glass, illumination ensembles, noise)

from ._vitrail import (  # noqa: F401  (LTM and dictionary files, OpenEXR)
    FORMAT_VERSION,
    inspect,
    load,
    load_dictionary_exr,
    load_ltm,
    load_region,
    save_dictionary_exr,
    save_ltm,
)

__version__ = _vitrail.__version__


class VitrailWarning(UserWarning):
    """A recovery finished but its result deserves attention (under-determined, ill-conditioned...)."""


def _warn_from(ltm: Ltm, stacklevel: int = 3) -> Ltm:
    text = ltm.metadata.get("warning")
    if text:
        for line in str(text).splitlines():
            _warnings.warn(line, VitrailWarning, stacklevel=stacklevel)
    return ltm


def recover_banded(Y, L, geometry: BandGeometry, *, threads: int = 0, tolerance: float = 1e-10,
                   warm_start: bool = True, saturation="auto", progress=None) -> Ltm:
    """Controlled one-off recovery, eq. (7): exact per-pixel non-negative least squares.

    Parameters
    ----------
    Y : array (P, H_c, W_c, C)
        Observations, scene-linear.
    L : array (P, H_l, W_l, C) or (P, H_l, W_l, 1)
        Illuminations (one light channel means white light shared by every channel).
    geometry : BandGeometry
    threads : int
        0 uses every core.
    tolerance : float
        Relative KKT tolerance of each solve.
    saturation : "auto", float or None
        Observations at or above this level are left out of their pixel's fit, like missing
        frames: a clipped value says only "at least this much", and fitting it as the value
        biases the whole window low. "auto" (default) finds a clip in the stack — its largest
        finite value, when at least 0.1% of the values (and four) equal it exactly; noisy data
        that never clipped reach their maximum once. None uses every finite value. Reported as
        ``metadata["saturated_observations"]`` and ``["saturation_level"]``, with a warning.
    progress : callable(fraction) -> bool | None, optional
        Called as the work advances; return False (or press Ctrl-C) to cancel.

    Returns
    -------
    Ltm
        ``ltm.metadata`` reports ``underdetermined`` (P <= nu), ``ill_conditioned_windows`` and
        ``max_window_condition`` (cond(L_n) above 1e3: exact but noise-amplifying), solver
        outcomes and warnings; each warning is also issued as a :class:`VitrailWarning`.
    """
    ltm = _vitrail.recover_banded(Y, L, geometry, threads=threads, tolerance=tolerance,
                                  warm_start=warm_start, saturation=saturation, progress=progress)
    return _warn_from(ltm)


def recover_sparse(Y, L, geometry: BandGeometry, dictionary, mu="auto", shift: int = 0, *,
                   shift_mode: str = "auto", coupled: bool = False, mu_scale: float = 1.0,
                   threads: int = 0, tolerance: float = 1e-8, warm_start: bool = True,
                   working_set: bool = True, prune: bool = True, prune_significance: float = 8.0,
                   prune_max_rss_increase: float = 1.0, max_terms: int = 0,
                   weight_bits: int | str = "auto", saturation="auto", ensemble: int | str = "auto",
                   ensemble_fraction: float = 0.9, ensemble_seed: int = 0,
                   ensemble_calibrate_mass: bool = True, progress=None) -> Ltm:
    """Sparse recovery in a material dictionary, eqs. (10), (11), (12): returns a coded Ltm.

    Parameters
    ----------
    Y, L : arrays (P, H_c, W_c, C) and (P, H_l, W_l, C or 1)
    geometry : BandGeometry
        Its window must be the dictionary's; the result's window is ``window + 2 * shift``.
    dictionary : Dictionary
        Non-negative unit-mass atoms (``vitrail.learn_dictionary``).
    mu : "auto", float, array (H_c, W_c, C), or "unbounded"/None
        The l1 radius of eq. (10). Atoms have unit mass, so it bounds each pixel's total
        transmittance. "auto" (no knowledge of the truth): a first uncapped pass estimates
        each pixel's transmittance (its code's mass); rows whose mass exceeds ``mu_scale`` times
        the channel's 99th percentile are solved again capped at that bound.
    shift : int
        delta of eq. (11): translated windows in [-delta, delta]^2, combined by ``shift_mode``
        "average" (the paper's Appendix) or "joint" (one solve over all translated atoms);
        "auto" (default) takes joint when P exceeds the material's support cells (the
        dictionary's ``support``² ; nu/2 if unknown) — the enlarged cone represents the glass
        far better but only such data can choose among its atoms — else the centre window
        alone (translations would only add freedom the data cannot pin down). P counts the
        directions of light the data resolve (``metadata["resolved_frames"]``: window-Gram
        eigenvalues above a 1% noise floor), so natural light, whose frames repeat one scene
        (~20 resolved of 105), gets the centre window.
    coupled : bool
        Eq. (12): three codes per output channel over the stacked RGB window; better
        conditioned under natural light whose channels differ, at the cost of colour in the
        incident light.

        When to choose which (measured in ``docs/decisions.md``, "Eq. (10) or eq. (12)";
        reproduce with ``examples/natural_light_demo.py --size 32``):

        - glass that transports each colour channel on its own (eq. 10's premise): the two are
          about equal, and eq. (10) is the exact model, keeps the incident light's colour and is
          faster (``bench/bench_speed_accuracy.py`` times both); but each channel is only as good
          as its own conditioning, and eq. (12) cannot rescue a badly conditioned one.
        - spectrally uniform light (eq. 12's premise, Appendix: the glass transports the
          luminance of the incident light to each output channel): eq. (12) is far better and
          even across channels; eq. (10) reads only its own light channel, so the sky's colour
          and its differently conditioned channels go into T.

        Choose eq. (10) for controlled white light, or natural light whose channels are about
        equally well conditioned and whose colour must survive relighting; choose eq. (12) when
        the channels' conditioning differs (compare
        ``vitrail.simulate.condition_numbers(L)`` per channel) and relighting is mostly by
        spectrally flat light, accepting that the incident light's colour is not modelled.
    working_set : bool
        Solve each pixel on the atoms its neighbours' codes use, check the solution against the
        whole dictionary (one product) and solve again with any atom that violates optimality,
        until none does (default): the same certified optimum as a solve over all atoms, several
        times faster at K = 1024 (``bench/bench_sparse.py --scale``). False: every solve over
        the whole dictionary.
    prune : bool
        Compact codes (default): each row is then pruned by backward elimination on the same
        data and its kept terms refit (see :func:`prune_codes`); about half of the terms remain
        and relit PSNR does not drop. ``prune_significance``, ``prune_max_rss_increase``,
        ``max_terms`` and ``weight_bits`` are :func:`prune_codes`' ``significance``,
        ``max_rss_increase``, ``max_terms`` and ``weight_bits``. ``prune=False`` keeps the
        solver's full codes.
    saturation : "auto", float or None
        Clipped observations left out of their fit, as :func:`recover_banded`.
    ensemble : "auto", int
        N >= 1: the mean of N recoveries, each from its own random ``ensemble_fraction`` of the
        frames (drawn from ``ensemble_seed``; the subsets are in ``metadata["ensemble_subsets"]``),
        merged into one coded LTM (the union of the members' terms, weights averaged). For few
        patterns (P well below window²), where one solve's sparse optimum is picked among many by
        the noise; from P ≈ window²/2 a floodlight relit loses. N times the cost. 0: one
        recovery. "auto" (default): 16 members when 3 P < window² (the dictionary's window;
        ``metadata["ensemble_rule"]`` then says so), else one recovery. Measured in
        ``docs/decisions.md``, "Bagging eq. (10) over frame subsets" (``bench/bench_ensemble.py``).
    ensemble_calibrate_mass : bool
        With an ensemble (default on): each member is also solved by eq. (7), both predict the
        frames the member left out, and the stacking weight w in [0, 1] fit there moves each
        pixel-channel's mass (its floodlight response) to w x the mean's + (1 - w) x eq. (7)'s on
        all frames, by scaling its code weights (``metadata["ensemble_mass_weight"]``). Few
        patterns leave the mass least determined; eq. (7)'s errs independently of the prior's.
        Only for frames as independent as controlled patterns (``ensemble_frame_directions``, the
        directions they resolve, near their count); sky frames repeat one scene, a held-out one
        tests nothing, and they are left uncalibrated (``ensemble_mass_calibrated`` = 0).

    Returns
    -------
    Ltm
        Coded. ``ltm.metadata`` reports, besides the solves: ``underdetermined``,
        ``ill_conditioned_windows`` and ``max_window_condition`` (cond(L_n) over each window's lit
        cells and distinct frames; above the flag's bound noise, not the data, decides the codes,
        and a warning says so), ``pixels_missing_frames`` and the saturation figures.
    """
    ltm = _vitrail.recover_sparse(Y, L, geometry, dictionary, mu, shift, shift_mode=shift_mode,
                                  coupled=coupled, mu_scale=mu_scale, threads=threads,
                                  tolerance=tolerance, warm_start=warm_start, working_set=working_set,
                                  prune=prune, prune_significance=prune_significance,
                                  prune_max_rss_increase=prune_max_rss_increase, max_terms=max_terms,
                                  weight_bits=weight_bits, saturation=saturation, ensemble=ensemble,
                                  ensemble_fraction=ensemble_fraction, ensemble_seed=ensemble_seed,
                                  ensemble_calibrate_mass=ensemble_calibrate_mass, progress=progress)
    return _warn_from(ltm)


__all__ = [
    "BandGeometry", "Cancelled", "Coupling", "Error", "FormatError", "IoError", "Ltm",
    "VitrailWarning", "nnls", "nnls_gram", "pack_rgba", "psnr", "recover_banded", "relight", "snr", "__version__",
]
__all__ += ["ColorConfig", "ColorProcessor", "convert_color_space", "convert_colorspace", "to_display", "recover_sparse"]
__all__ += ["Dictionary", "lasso_homotopy", "learn_dictionary", "load_dictionary", "save_dictionary", "training_set"]
__all__ += ["simulate"]
__all__ += ["FORMAT_VERSION", "inspect", "load", "load_dictionary_exr", "load_ltm", "load_region", "save_dictionary_exr", "save_ltm"]
__all__ += ["L1BallSolver", "factored_gram", "l1ball", "l1ball_factored", "l1ball_gram", "nn_lasso", "nn_lasso_gram"]

from .baselines import Compactness, compactness, recover_block_sparse, recover_l1l2  # noqa: E402,F401  (Fig. 17)

__all__ += ["Compactness", "compactness", "recover_block_sparse", "recover_l1l2"]

from .tiled import StackSource, recover_tiled, tile_geometry  # noqa: E402,F401  (tiled, out-of-core recovery)

__all__ += ["StackSource", "recover_tiled", "tile_geometry"]

from .screening import ScreeningReport, screen_frames  # noqa: E402,F401  (natural light: frame screening)

__all__ += ["ScreeningReport", "screen_frames"]

from ._vitrail import (  # noqa: E402,F401  (model tiers, LOD pyramid, fast relighting)
    LodPyramid,
    PreparedRelighter,
    TierReport,
    assemble_tiers,
    build_candidate,
    choose_level,
    choose_tiers,
    coarsen,
    fit_banded,
    fit_coded,
    fit_homogeneous,
    fit_homogeneous_from_data,
    fit_transmittance,
    lod_pyramid,
    pool_light,
)

__all__ += ["LodPyramid", "PreparedRelighter", "TierReport", "assemble_tiers", "build_candidate", "choose_level", "choose_tiers",
            "coarsen", "fit_banded", "fit_coded", "fit_homogeneous", "fit_homogeneous_from_data", "fit_transmittance", "lod_pyramid", "pool_light"]

from .capture import (  # noqa: E402,F401  (image files, capture manifests, HDR brackets)
    FileStackSource,
    Manifest,
    image_info,
    init_manifest,
    load_manifest,
    merge_brackets,
    read_image,
    write_image,
    write_preview,
)

__all__ += ["FileStackSource", "Manifest", "image_info", "init_manifest", "load_manifest", "merge_brackets",
            "read_image", "write_image", "write_preview"]

from ._vitrail import prune_codes, prune_codes_by_weight  # noqa: E402,F401  (compact coded LTMs)
from .storage import format_storage_report, storage_report  # noqa: E402,F401  (file size against the band)

__all__ += ["format_storage_report", "prune_codes", "prune_codes_by_weight", "storage_report"]

from .calibration import (  # noqa: E402,F401  (camera-to-light calibration; OpenCV and scipy loaded on use)
    Calibration,
    calibrate,
    calibrate_from_points,
    calibration_frame_names,
    calibration_patterns,
)

__all__ += ["Calibration", "calibrate", "calibrate_from_points", "calibration_frame_names", "calibration_patterns"]

from .planning import CapturePlan, plan_capture  # noqa: E402,F401  (what a capture resolves, before recovery)

__all__ += ["CapturePlan", "plan_capture"]
