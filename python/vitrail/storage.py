"""How much disk an LTM file takes, against the float32 band it stands for.

``storage_report(path)`` reads only the headers (``vitrail.inspect``) and reports bytes per
camera pixel and the ratio to the float32 band ``H_c W_c C S nu 4`` bytes (S = C for
colour-coupled LTMs), and for coded files the parts: codes (bytes per term, terms per row) and
the dictionary.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Union

from ._vitrail import inspect


def storage_report(path: Union[str, "os.PathLike[str]"]) -> Dict[str, Any]:
    """Size figures of an LTM file (banded or coded); a dictionary file is refused.

    Returns a dict with ``file_bytes``, ``bytes_per_pixel``, ``band_bytes`` (the float32 band
    of the LTM's window), ``ratio`` (file / band), and for coded files ``codes_bytes``,
    ``dictionary_bytes``, ``header_bytes``, ``terms``, ``terms_per_row``, ``bytes_per_term``
    (codes part / terms), ``codes_bytes_per_pixel``, and ``ratio_atom_window``: the file
    against the float32 band of the atoms' own window (w_d < w when codes carry shifts).
    """
    info = inspect(os.fspath(path))
    kind = info.get("kind")
    if kind not in ("banded", "coded"):
        raise ValueError(f"storage_report: {os.fspath(path)} is a {kind} file, not an LTM")
    width, height = info["camera_size"]
    pixels = width * height
    channels = info["channels"]
    slots = channels if str(info["coupling"]).lower().startswith("coupled") else 1
    window = info["window"]
    band = pixels * channels * slots * window * window * 4
    out: Dict[str, Any] = {
        "path": info["path"],
        "kind": kind,
        "pixels": pixels,
        "file_bytes": info["file_bytes"],
        "header_bytes": info["header_bytes"],
        "bytes_per_pixel": info["file_bytes"] / pixels,
        "band_bytes": band,
        "ratio": info["file_bytes"] / band,
    }
    if kind == "coded":
        parts = {p["name"]: p for p in info["parts"]}
        codes = parts["codes"]["bytes"]
        terms = info["terms"]
        rows = pixels * channels * slots
        wd = info["atom_window"]
        out.update(
            codes_bytes=codes,
            dictionary_bytes=parts["dictionary"]["bytes"],
            terms=terms,
            terms_per_row=terms / rows,
            bytes_per_term=codes / terms if terms else 0.0,
            codes_bytes_per_pixel=codes / pixels,
            ratio_atom_window=info["file_bytes"] / (pixels * channels * slots * wd * wd * 4),
        )
    return out


def format_storage_report(report: Dict[str, Any]) -> str:
    """One line for people: bytes per pixel and the ratio to the float32 band."""
    text = (f"{report['file_bytes']} bytes, {report['bytes_per_pixel']:.1f} B/pixel, "
            f"{report['ratio']:.3f} of the float32 band ({report['band_bytes']} bytes)")
    if report["kind"] == "coded":
        text += (f"; codes {report['codes_bytes_per_pixel']:.1f} B/pixel, {report['terms_per_row']:.2f} terms/row, "
                 f"{report['bytes_per_term']:.2f} B/term; dictionary {report['dictionary_bytes']} bytes")
    return text
