"""Captures on disk: image files, capture manifests and HDR brackets (``vitrail.load_manifest``).

A capture manifest (TOML or JSON, ``docs/capture_manifest.md``) lists the observation /
illumination pairs of an acquisition, each one image file or an exposure bracket, with the
geometry and the colour spaces. ``load_manifest`` reads and checks it; its ``observations`` and
``illuminations`` are :class:`FileStackSource` stacks that read frames region by region,
merging brackets and converting into the working colour space on the fly.

>>> m = vitrail.load_manifest("capture.toml")                        # doctest: +SKIP
>>> Y, L = m.observations.read_all(), m.illuminations.read_all()      # doctest: +SKIP
>>> ltm = vitrail.recover_banded(Y, L, m.geometry)                   # doctest: +SKIP
"""
from __future__ import annotations

import os
from typing import List, Optional, Sequence, Tuple

from . import _vitrail
from ._renamed import renamed_keywords, take_renamed

FileStackSource = _vitrail.FileStackSource
read_image = _vitrail.read_image
image_info = _vitrail.image_info
# color_space is the colour space keyword; colorspace= still works (deprecated).
write_image = renamed_keywords(_vitrail.write_image, colorspace="color_space")
write_preview = renamed_keywords(_vitrail.write_preview, colorspace="color_space")
merge_brackets = renamed_keywords(_vitrail.merge_brackets, colorspace="color_space")


class Manifest:
    """A loaded capture manifest: geometry, working colour space, pairs and their stack sources.

    Attributes
    ----------
    path, folder : str
        The manifest file and the folder its relative paths resolve against.
    working_space : str
        The OCIO colour space every frame is converted into (recorded in recovered LTMs).
    geometry : BandGeometry
    pairs : list of dict
        Every pair (``index``, ``observation``, ``illumination``, ``skip``), files absolute.
    frames : int
        Pairs not skipped: the frames of ``observations`` / ``illuminations``.
    skipped : list of (index, reason)
    """

    def __init__(self, native, config=None):
        self._native = native
        self._config = config
        self._sources = {}

    # -- what the file says ----------------------------------------------------------------
    path = property(lambda self: self._native.path)
    folder = property(lambda self: self._native.folder)
    working_space = property(lambda self: self._native.working_space)
    geometry = property(lambda self: self._native.geometry)
    pairs = property(lambda self: self._native.pairs)
    frames = property(lambda self: self._native.frames)
    skipped = property(lambda self: self._native.skipped)
    calibration = property(lambda self: self._native.calibration,
                           doc="The [calibration] table (frames, period, output, pending) or None.")
    geometry_dict = property(lambda self: self._native.geometry_dict)

    def __len__(self) -> int:
        return self.frames

    def __repr__(self) -> str:
        return repr(self._native).replace("vitrail.Manifest", "vitrail.Manifest")

    # -- the images -----------------------------------------------------------------------
    def source(self, side: str) -> FileStackSource:
        """The :class:`FileStackSource` of ``side`` ('observations' or 'illuminations'), built once."""
        if side not in self._sources:
            self._sources[side] = self._native.source(side, self._config)
            if self._config is None:
                # Dask workers reopen it from the manifest (vitrail.distributed).
                from .distributed import remember_manifest_source
                remember_manifest_source(self._sources[side], self.path, side)
        return self._sources[side]

    @property
    def observations(self) -> FileStackSource:
        """Observation frames ``(P, H_c, W_c, C)`` in the working space, read on demand."""
        return self.source("observations")

    @property
    def illuminations(self) -> FileStackSource:
        """Illumination frames ``(P, H_l, W_l, C or 1)`` in the working space, read on demand."""
        return self.source("illuminations")

    def calibration_frames(self) -> FileStackSource:
        """The calibration frames ``(Q, H_c, W_c, C)`` in the working space, read on demand (the
        order of ``vitrail.calibration_frame_names``); ValueError when the manifest names none."""
        return self._native.calibration_source(self._config)

    def read_stacks(self, threads: int = 0, progress=None):
        """Both stacks in memory: ``(Y, L)`` as float32 ``(P, H, W, C)`` arrays.

        ``progress(fraction)`` follows the observations then the illuminations (each half).
        """
        obs, ill = self.observations, self.illuminations
        if progress is None:
            return obs.read_all(threads=threads), ill.read_all(threads=threads)
        Y = obs.read_all(threads=threads, progress=lambda f: progress(0.5 * f))
        L = ill.read_all(threads=threads, progress=lambda f: progress(0.5 + 0.5 * f))
        return Y, L

    # -- checks and saving ----------------------------------------------------------------
    def check(self) -> List[str]:
        """Every problem found reading all the files' headers, one message each; ``[]`` if usable."""
        return self._native.check(self._config)

    def save(self, path) -> None:
        """Writes the manifest as TOML (.toml) or JSON (.json), paths relative to its folder."""
        self._native.save(os.fspath(path))


def load_manifest(path, *, check: bool = True, config=None) -> Manifest:
    """Reads a capture manifest (TOML or JSON) and checks it.

    Parameters
    ----------
    path : str or PathLike
    check : bool
        Also read every file's header (existence, sizes against the geometry, channels, exposure
        data). ``False`` checks only the manifest itself; :meth:`Manifest.check` lists the rest.
    config : ColorConfig, optional
        The OCIO config naming the colour spaces (default: the config in effect).

    Raises
    ------
    OSError
        The manifest cannot be read.
    vitrail.FormatError
        Every problem found, one per line, each naming the entry and the file.
    """
    return Manifest(_vitrail._load_manifest(os.fspath(path), check=check, config=config), config)


def init_manifest(folder, *, observations: str = "obs_*", illuminations: str = "light_*", out=None,
                  working_space: Optional[str] = None, observation_color_space: Optional[str] = None,
                  illumination_color_space: Optional[str] = None, window: int = 9, bracket: int = 0,
                  ev: Optional[Sequence[float]] = None, config=None, observation_colorspace: Optional[str] = None,
                  illumination_colorspace: Optional[str] = None) -> Manifest:
    """A manifest for the images of ``folder`` named by glob patterns, paired in natural order.

    Sizes come from the first files' headers; colour spaces default to the OCIO config's file rules
    (EXR/HDR scene-linear, PNG/JPEG sRGB). With ``bracket=N`` every N consecutive observation files
    form one exposure bracket, exposures from ``ev`` (N stops values) or else each file's EXIF.
    With ``out`` (a .toml or .json path) the manifest is written there and loaded back (so the
    result is exactly what the file says), else it is returned unsaved. (``observation_colorspace`` /
    ``illumination_colorspace``, the old spellings, still work and warn.)
    """
    spaces = {"observation_color_space": observation_color_space, "illumination_color_space": illumination_color_space}
    for old, value in (("observation_colorspace", observation_colorspace),
                       ("illumination_colorspace", illumination_colorspace)):
        if value is not None:
            new = old.replace("colorspace", "color_space")
            given = {old: value, **({new: spaces[new]} if spaces[new] is not None else {})}
            take_renamed(given, "init_manifest", old, new)
            spaces[new] = given[new]
    native = _vitrail._manifest_for_folder(
        os.fspath(folder), observations, illuminations, working_space or "", spaces["observation_color_space"] or "",
        spaces["illumination_color_space"] or "", int(window), bracket=int(bracket),
        ev=[float(e) for e in (ev or [])], config=config)
    if out is None:
        return Manifest(native, config)
    native.save(os.fspath(out))
    return load_manifest(out, config=config)


__all__ = ["FileStackSource", "Manifest", "image_info", "init_manifest", "load_manifest", "merge_brackets",
           "read_image", "write_image", "write_preview"]
