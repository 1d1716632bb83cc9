"""``vitrail info``: the headers of an LTM or dictionary file, or of any other image file."""
from __future__ import annotations

import json
from typing import Any, List, Tuple

import numpy as np

from ._args import Formatter
from ._errors import EXIT_OK
from ._files import check_exists


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "info", formatter_class=Formatter, help="describe an LTM, dictionary or image file",
        description="Print the headers of an LTM or dictionary file (only headers are read): kind, "
                    "sizes, window, atoms, terms, colour space, metadata, parts and bytes. For any "
                    "other image file (EXR, TIFF, PNG, JPEG, HDR, ...): format, size, channels, pixel "
                    "type, tiles, colour space and EXIF exposure.")
    p.add_argument("file", metavar="FILE", help="LTM, dictionary or image file")
    p.add_argument("--json", action="store_true", help="print everything vitrail.inspect reports as JSON")
    p.add_argument("--attributes", action="store_true", help="also list every raw vitrail: attribute")
    p.set_defaults(func=run, parser=p)


def run(args) -> int:
    import vitrail

    check_exists(args.file)
    if not args.file.lower().endswith(".exr"):
        return _image_info(args, vitrail.image_info(args.file))
    try:
        info = vitrail.inspect(args.file)
    except vitrail.FormatError as exc:
        if not _not_a_vitrail_file(exc):
            raise  # a damaged LTM or dictionary file: the reader's message names it and says why
        try:  # an EXR, but not an LTM or dictionary: describe it as an image
            image = vitrail.image_info(args.file)
        except OSError:
            raise exc from None  # the LTM reader's message says more about a broken file
        return _image_info(args, image)
    if args.json:
        print(json.dumps(_jsonable(info), indent=2, sort_keys=False))
        return EXIT_OK
    rows: List[Tuple[str, str]] = [("file", str(info.get("path", args.file))), ("kind", str(info.get("kind")))]
    if "file_bytes" in info:
        rows.append(("size", f"{_human_bytes(info['file_bytes'])} ({info['file_bytes']} bytes, "
                             f"headers {info.get('header_bytes', '?')})"))
    for key, label in (("format_version", "format version"), ("library_version", "written by")):
        if key in info:
            rows.append((label, str(info[key])))
    if "camera_size" in info:
        rows.append(("camera", _wh(info["camera_size"])))
    if "light_size" in info:
        rows.append(("light", _wh(info["light_size"])))
    if "window" in info:
        rows.append(("window", f"{info['window']}x{info['window']}"))
    if info.get("affine") is not None:
        rows.append(("affine", str(info["affine"])))
    if info.get("map") in ("homography", "dense"):
        g = info["geometry"]
        what = ("homography " + str([[round(float(v), 6) for v in row] for row in g.homography])
                if info["map"] == "homography" else "dense (measured, part 'cameraToLight')")
        if info.get("blind_pixels"):
            what += f"; {info['blind_pixels']} camera pixel(s) see no light plane"
        rows.append(("map", what))
    for key, label in (("channels", "channels"), ("coupling", "coupling")):
        if key in info:
            rows.append((label, str(info[key])))
    if "atom_count" in info:
        rows.append(("atoms", f"{info['atom_count']} of {info.get('atom_window', '?')}x{info.get('atom_window', '?')}"))
    if "shift" in info:
        rows.append(("shift", str(info["shift"])))
    if "terms" in info:
        rows.append(("terms", str(info["terms"])))
    for key, label in (("color_space", "colour space"), ("units", "units")):
        if key in info:
            rows.append((label, str(info[key])))
    if info.get("kind") in ("banded", "coded"):
        store = vitrail.storage_report(args.file)
        text = f"{store['bytes_per_pixel']:.1f} B/pixel, {store['ratio']:.3f} of the float32 band"
        if "terms_per_row" in store:
            text += f", {store['terms_per_row']:.1f} terms/row at {store['bytes_per_term']:.2f} B/term"
        rows.append(("storage", text))
    width = max(len(k) for k, _ in rows)
    out = [f"{k:<{width}}  {v}" for k, v in rows]
    md = info.get("metadata") or {}
    if md:
        out.append("metadata:")
        mw = max(len(str(k)) for k in md)
        for k in sorted(md):
            v = md[k]
            text = f"{v:.6g}" if isinstance(v, float) else str(v)
            out.append(f"  {str(k):<{mw}}  {text}")
    parts = info.get("parts") or []
    if parts:
        out.append("parts:")
        for p in parts:
            chans = ", ".join(str(c) for c in p.get("channels", []))
            out.append(f"  {p.get('name')}: {p.get('type')} {_wh(p.get('size'), '')}, tile {_wh(p.get('tile'), '')}, "
                       f"{p.get('compression')}, {p.get('chunks')} chunk(s), {_human_bytes(p.get('bytes'))} "
                       f"[{chans}]")
    if args.attributes:
        attrs = info.get("attributes") or {}
        out.append("attributes:")
        for k in sorted(attrs):
            out.append(f"  {k} = {attrs[k]}")
    print("\n".join(out))
    return EXIT_OK


# How the LTM reader (vitrail.inspect) says a file is not one of its own: no OpenEXR magic number,
# or headers no VITRAIL file has (above all no vitrail:formatVersion in the first), checked before
# the checksums, tiles and offsets. Any other FormatError is about a VITRAIL file it found damaged
# (truncated, checksum mismatch, ...), whose headers OpenImageIO would still read as a plain image:
# report it, never describe it (issue 15).
_NOT_VITRAIL = ("not a VITRAIL file", "not an OpenEXR file")


def _not_a_vitrail_file(exc: Exception) -> bool:
    return any(words in str(exc) for words in _NOT_VITRAIL)


def _image_info(args, info: dict) -> int:
    if args.json:
        print(json.dumps(_jsonable(info), indent=2))
        return EXIT_OK
    tile = f", tiles {_wh(info['tile'], '')}" if info.get("tiled") else ", scanlines"
    rows = [("file", str(info["path"])), ("kind", f"image ({info['format']})"), ("size", _wh(info["size"])),
            ("channels", f"{info['channels']} ({', '.join(info['channel_names'])})"),
            ("pixels", f"{info['pixel_type']}{tile}"),
            ("colour space", info["color_space"] or "(not declared; the OCIO file rules apply)")]
    if info.get("exposure_time"):
        rows.append(("exposure", f"{info['exposure_time']:.6g} s"))
    if info.get("subimages", 1) > 1:
        rows.append(("subimages", f"{info['subimages']} (only the first is read)"))
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"{k:<{width}}  {v}" for k, v in rows))
    return EXIT_OK


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _human_bytes(n: Any) -> str:
    try:
        n = float(n)
    except (TypeError, ValueError):
        return str(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{int(n)} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)  # pragma: no cover


def _wh(v: Any, suffix: str = " (W x H)") -> str:
    try:
        return f"{int(v[0])}x{int(v[1])}{suffix}"
    except (TypeError, ValueError, IndexError):
        return str(v)
