"""Tiled, out-of-core recovery with resume (``vitrail.recover_tiled``)."""
from __future__ import annotations

import os
import warnings as _warnings

from . import _vitrail

StackSource = _vitrail.StackSource
tile_geometry = _vitrail.tile_geometry


def recover_tiled(observations, illuminations, geometry, output, *, method: str = "banded",
                  dictionary=None, tile: int = 256, resume: bool = True, progress=None,
                  scratch: str | None = None, threads: int = 0, compression: str = "zip",
                  color_space: str = "", units: str = "", client=None, **method_options) -> dict:
    """Recover an LTM tile by tile into the file ``output``, reading only what each tile needs.

    Parameters
    ----------
    observations, illuminations : StackSource, array (P, H, W, C), or an object with
        ``frames``, ``size`` ((width, height)), ``channels`` and
        ``read(frame, x, y, width, height) -> (height, width, C)`` (``describe(frame)`` optional).
    geometry : BandGeometry
    output : str
        The LTM file (OpenEXR) to write; it appears atomically when every tile is done.
    method : "banded" (eq. 7) or "sparse" (eqs. 10-12, needs ``dictionary``)
    tile : int
        Tile edge in camera pixels. Peak memory grows with tile² x P, not with the camera.
    resume : bool
        Reuse the finished tiles of an interrupted run of the same job kept in
        ``scratch`` (default ``output + ".partial"``); a scratch directory of another job is
        refused. False discards it and starts over.
    color_space : str
        OCIO name of the space the inputs were converted into (recorded in the file; empty:
        "Linear Rec.709"). A capture manifest's working space, for instance.
    units : str
        What the weights measure (recorded in the file; empty: "relative transmittance").
    progress : callable(fraction) -> bool | None
        Return False (or Ctrl-C) to cancel: ``vitrail.Cancelled`` is raised, finished tiles stay.
    client : dask.distributed.Client, optional
        Compute the tiles on the client's workers, one task per tile (``vitrail.distributed``):
        the inputs, ``output``'s folder and ``scratch`` must be on storage every worker shares.
        The file is byte-identical to a run without a client. ``threads`` is then per task.
    **method_options
        Those of ``recover_banded`` (tolerance, warm_start, saturation) or ``recover_sparse``
        (mu, shift, shift_mode, coupled, mu_scale, tolerance, warm_start, saturation, prune,
        prune_significance, prune_max_rss_increase, max_terms, weight_bits). ``saturation="auto"``
        looks for the clip in each tile's observations. Each tile is one recovery: no
        ``ensemble`` (with few patterns, 3 P < window², ``recover_sparse``'s default averages 16
        in memory; pass it ``ensemble=0`` for the tiled result).

    Returns
    -------
    dict
        ``path``, ``tiles``, ``tiles_computed``, ``tiles_reused``, ``tiles_corrupt`` (scratch
        tiles that failed their checksum and were redone), for ``mu="auto"`` the first pass's
        counts and ``rows_capped``, and ``metadata`` (the file's, plus the counts).
    """
    options = dict(method=method, dictionary=dictionary, tile=tile, resume=resume,
                   scratch="" if scratch is None else os.fspath(scratch), compression=compression,
                   color_space=color_space, units=units, **method_options)
    if client is not None:
        from .distributed import recover_tiled_distributed
        report = recover_tiled_distributed(observations, illuminations, geometry, output, client=client,
                                           progress=progress, threads=threads, **options)
    else:
        report = _vitrail.recover_tiled(observations, illuminations, geometry, os.fspath(output), threads=threads,
                                        progress=progress, **options)
    text = report["metadata"].get("warning")
    if text:
        from . import VitrailWarning
        for line in str(text).splitlines():
            _warnings.warn(line, VitrailWarning, stacklevel=2)
    return report


__all__ = ["StackSource", "recover_tiled", "tile_geometry"]
