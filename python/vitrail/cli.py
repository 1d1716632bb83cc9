"""The ``vitrail`` command line: a thin layer over the :mod:`vitrail` module.

Subcommands::

    vitrail simulate --out DIR            simulated acquisition: truth.exr, patterns.npy, observations.npy
    vitrail learn LTM.exr ... --out D.exr  a material dictionary (Algorithm 1)
    vitrail recover ... --out ltm.exr     eq. (7), or eqs. (10)-(12) with --dictionary
    vitrail relight LTM.exr --light l.npy --out out.png|out.npy
    vitrail info FILE.exr [--json]        the headers of an LTM or dictionary file

Exit codes: 0 success, 1 runtime failure (vitrail.Error, OSError), 2 bad usage or arguments
(including a ValueError from the library), 130 cancelled (Ctrl-C). Errors are written to stderr
as ``vitrail <command>: error: <message>``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_CANCELLED = 0, 1, 2, 130

MANIFEST_FORMAT = "vitrail-simulation"


class CliError(Exception):
    """An error to report as ``vitrail <cmd>: error: <message>`` with exit code ``code``."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


# ----------------------------------------------------------------------------------------------
# helpers

def _vitrail():
    import vitrail  # imported lazily so that `vitrail --help` stays fast

    return vitrail


def _check_exists(path: str) -> None:
    if not os.path.exists(path):
        raise CliError(f"{path}: no such file", EXIT_FAILURE)
    if os.path.isdir(path):
        raise CliError(f"{path}: is a directory, expected a file", EXIT_USAGE)


def _load_npy(path: str, what: str) -> np.ndarray:
    """A float32 C-contiguous array from a .npy file, with errors naming the file."""
    _check_exists(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, EOFError) as exc:
        raise CliError(f"{path}: not a readable .npy array ({what}): {exc}", EXIT_USAGE) from None
    except OSError as exc:
        raise CliError(f"{path}: cannot read {what}: {exc.strerror or exc}", EXIT_FAILURE) from None
    if isinstance(arr, np.lib.npyio.NpzFile):  # pragma: no cover - .npz given
        raise CliError(f"{path}: an .npz archive; expected a single .npy array ({what})", EXIT_USAGE)
    if arr.dtype.kind not in "fiub":
        raise CliError(f"{path}: {what} must be numeric, got dtype {arr.dtype}", EXIT_USAGE)
    return np.ascontiguousarray(arr, dtype=np.float32)


def _stack(path: str, what: str, size: Optional[Tuple[int, int]], size_name: str) -> np.ndarray:
    """A (P, H, W, C) stack; ``size`` is (W, H) when known."""
    arr = _load_npy(path, what)
    if arr.ndim != 4:
        raise CliError(f"{path}: expected shape (P, H, W, C), got {tuple(arr.shape)}", EXIT_USAGE)
    if size is not None and (arr.shape[2], arr.shape[1]) != tuple(size):
        raise CliError(f"{path}: {what} are {arr.shape[2]}x{arr.shape[1]} (W x H) but {size_name} is "
                       f"{size[0]}x{size[1]}; expected shape (P, {size[1]}, {size[0]}, C), got "
                       f"{tuple(arr.shape)}", EXIT_USAGE)
    return arr


class _Progress:
    """A tqdm bar (on stderr, hidden when stderr is not a terminal) fed by the library's
    ``progress(fraction)`` callback; returns False once cancelled so the library stops."""

    def __init__(self, desc: str, enabled: bool = True):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency of the dev tree
                tqdm = None
            if tqdm is not None:
                isatty = getattr(sys.stderr, "isatty", lambda: False)
                try:
                    tty = bool(isatty())
                except (ValueError, OSError):
                    tty = False
                self.bar = tqdm(total=1000, desc=desc, file=sys.stderr, disable=not tty, leave=False,
                                bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]")

    def __call__(self, fraction: float) -> bool:
        if self.bar is not None:
            target = int(round(max(0.0, min(1.0, float(fraction))) * 1000))
            if target > self.bar.n:
                self.bar.update(target - self.bar.n)
        return True

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _report_warnings(cmd: str, caught: Sequence[warnings.WarningMessage]) -> None:
    seen = set()
    for w in caught:
        text = str(w.message)
        if text not in seen:
            seen.add(text)
            print(f"vitrail {cmd}: warning: {text}", file=sys.stderr)


def _save_ltm(ltm, path: str, compression: str) -> None:
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CliError(f"{path}: output folder {parent} does not exist", EXIT_FAILURE)
    ltm.save(path, compression=compression)


def _size(value: Optional[Sequence[int]]) -> Optional[Tuple[int, int]]:
    return None if value is None else (int(value[0]), int(value[1]))


# ----------------------------------------------------------------------------------------------
# simulate

def cmd_simulate(args) -> int:
    vitrail = _vitrail()
    sim = vitrail.simulate
    out = args.out
    os.makedirs(out, exist_ok=True)
    g = vitrail.BandGeometry(camera_size=_size(args.camera), light_size=_size(args.light), window=args.window)
    slab = sim.glass(g, channels=args.channels, material=args.material, seed=args.seed, threads=args.threads)
    L = sim.patterns(args.kind, args.patterns, light_size=g.light_size, channels=1, seed=args.seed + 1,
                     threads=args.threads)
    Y = sim.observe(slab.ltm, L, noise=args.noise, seed=args.seed + 2, model=args.noise_model,
                    threads=args.threads)
    truth = os.path.join(out, "truth.exr")
    _save_ltm(slab.ltm, truth, "zip")
    np.save(os.path.join(out, "patterns.npy"), np.ascontiguousarray(L, dtype=np.float32))
    np.save(os.path.join(out, "observations.npy"), np.ascontiguousarray(Y, dtype=np.float32))
    manifest = {
        "format": MANIFEST_FORMAT,
        "version": 1,
        "truth": "truth.exr",
        "observations": "observations.npy",
        "illuminations": "patterns.npy",
        "patterns": int(L.shape[0]),
        "camera_size": list(g.camera_size),
        "light_size": list(g.light_size),
        "window": int(args.window),
        "channels": int(Y.shape[3]),
        "light_channels": int(L.shape[3]),
        "observations_shape": list(Y.shape),
        "illuminations_shape": list(L.shape),
        "kind": args.kind,
        "noise": float(args.noise),
        "noise_model": args.noise_model,
        "material": args.material,
        "seed": int(args.seed),
        "seeds": {"glass": int(args.seed), "patterns": int(args.seed) + 1, "noise": int(args.seed) + 2},
        "vitrail_version": vitrail.__version__,
    }
    path = os.path.join(out, "manifest.json")
    with open(path, "w", encoding="utf-8") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    if not args.quiet:
        print(f"wrote {truth}, {os.path.join(out, 'patterns.npy')} {tuple(L.shape)}, "
              f"{os.path.join(out, 'observations.npy')} {tuple(Y.shape)} and {path}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# learn

def cmd_learn(args) -> int:
    vitrail = _vitrail()
    ltms = []
    for path in args.ltms:
        _check_exists(path)
        obj = vitrail.load(path)
        if not isinstance(obj, vitrail.Ltm):
            raise CliError(f"{path}: a {type(obj).__name__.lower()} file; expected an LTM", EXIT_USAGE)
        ltms.append(obj)
    with _Progress("learn", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        D = vitrail.learn_dictionary(ltms, atoms=args.atoms, shift=args.shift, material=args.material,
                                     epochs=args.epochs, seed=args.seed, threshold=args.threshold,
                                     epsilon=args.epsilon, threads=args.threads, progress=bar)
    _report_warnings("learn", caught)
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise CliError(f"{args.out}: output folder {parent} does not exist", EXIT_FAILURE)
    vitrail.save_dictionary_exr(D, args.out)
    if not args.quiet:
        md = D.metadata
        snr = md.get("snr_db")
        extra = f", representation SNR {snr:.2f} dB" if isinstance(snr, (int, float)) else ""
        print(f"wrote {args.out}: {D.size} atoms of {D.window}x{D.window}{extra}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# recover

def _parse_mu(text: Optional[str]):
    if text is None:
        return "auto"
    t = text.strip().lower()
    if t in ("auto", "unbounded"):
        return t
    try:
        value = float(t)
    except ValueError:
        raise CliError(f"--mu: expected 'auto', 'unbounded' or a positive number, got {text!r}") from None
    if not value > 0 or not np.isfinite(value):
        raise CliError(f"--mu: must be a positive finite number, got {text!r}")
    return value


def _read_manifest(path: str) -> dict:
    _check_exists(path)
    try:
        with open(path, encoding="utf-8") as f:
            m = json.load(f)
    except json.JSONDecodeError as exc:
        raise CliError(f"{path}: not a valid JSON manifest: {exc}", EXIT_USAGE) from None
    if not isinstance(m, dict):
        raise CliError(f"{path}: expected a JSON object", EXIT_USAGE)
    for key in ("observations", "illuminations"):
        if not isinstance(m.get(key), str):
            raise CliError(f"{path}: missing {key!r} (a path to a .npy file)", EXIT_USAGE)
    return m


def cmd_recover(args, parser) -> int:
    vitrail = _vitrail()
    camera, light, window = _size(args.camera), _size(args.light), args.window
    if args.manifest:
        if args.observations or args.illuminations:
            parser.error("give either --manifest or --observations/--illuminations, not both")
        m = _read_manifest(args.manifest)
        base = os.path.dirname(os.path.abspath(args.manifest))
        obs_path = os.path.join(base, m["observations"])
        ill_path = os.path.join(base, m["illuminations"])
        try:
            if camera is None and m.get("camera_size") is not None:
                camera = _size(m["camera_size"])
            if light is None and m.get("light_size") is not None:
                light = _size(m["light_size"])
            if window is None and m.get("window") is not None:
                window = int(m["window"])
        except (TypeError, ValueError, IndexError):
            raise CliError(f"{args.manifest}: camera_size/light_size must be [W, H] and window an integer") from None
    else:
        if not args.observations or not args.illuminations:
            parser.error("give --observations and --illuminations (or --manifest)")
        obs_path, ill_path = args.observations, args.illuminations
    if args.dictionary is None:
        for flag, value in (("--mu", args.mu), ("--shift", args.shift), ("--shift-mode", args.shift_mode),
                            ("--mu-scale", args.mu_scale)):
            if value is not None:
                parser.error(f"{flag} needs --dictionary (sparse recovery, eqs. 10-12)")
        if args.coupled:
            parser.error("--coupled needs --dictionary (eq. 12)")
    mu = _parse_mu(args.mu) if args.dictionary else None
    if not args.out.lower().endswith(".exr"):
        parser.error(f"--out {args.out}: the LTM file must end in .exr")

    D = None
    if args.dictionary:
        _check_exists(args.dictionary)
        D = vitrail.load_dictionary_exr(args.dictionary)
        if window is None:
            window = int(D.window)
        elif window != int(D.window):
            raise CliError(f"{args.dictionary}: atoms are {D.window}x{D.window} but --window is {window}; "
                           f"the window must be the dictionary's", EXIT_USAGE)
    Y = _stack(obs_path, "observations", camera, "the camera (--camera W H)")
    L = _stack(ill_path, "illuminations", light, "the light plane (--light W H)")
    if Y.shape[0] != L.shape[0]:
        raise CliError(f"{obs_path}, {ill_path}: {Y.shape[0]} observation(s) but {L.shape[0]} "
                       f"illumination(s); each observation needs its illumination", EXIT_USAGE)
    if L.shape[3] not in (1, Y.shape[3]):
        raise CliError(f"{ill_path}: {L.shape[3]} light channel(s) but the observations have {Y.shape[3]}; "
                       f"expected 1 (white light) or {Y.shape[3]}", EXIT_USAGE)
    if camera is None:
        camera = (Y.shape[2], Y.shape[1])
    if light is None:
        light = (L.shape[2], L.shape[1])
    if window is None:
        window = 9
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window)

    with _Progress("recover", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if D is None:
            ltm = vitrail.recover_banded(Y, L, g, threads=args.threads, progress=bar)
        else:
            kwargs = dict(shift_mode=args.shift_mode or "auto", coupled=args.coupled,
                          mu_scale=1.0 if args.mu_scale is None else args.mu_scale,
                          threads=args.threads, progress=bar)
            ltm = vitrail.recover_sparse(Y, L, g, D, None if mu == "unbounded" else mu,
                                         1 if args.shift is None else args.shift, **kwargs)
    _report_warnings("recover", caught)
    _save_ltm(ltm, args.out, args.compression)
    if not args.quiet:
        md = ltm.metadata
        how = "eq. (7)" if D is None else f"{md.get('method', 'sparse')}"
        print(f"wrote {args.out}: {ltm.kind} LTM, camera {camera[0]}x{camera[1]}, light {light[0]}x{light[1]}, "
              f"window {ltm.geometry.window}, {ltm.channels} channel(s), P={Y.shape[0]}, {how}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# relight

_IMAGE_EXTS = (".npy", ".png", ".exr")


def _srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _read_light(path: str) -> np.ndarray:
    _check_exists(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        img = _load_npy(path, "light image")
    elif ext == ".png":
        import matplotlib.image as mpimg

        try:
            img = np.asarray(mpimg.imread(path), dtype=np.float32)
        except Exception as exc:  # PIL/matplotlib raise assorted errors
            raise CliError(f"{path}: cannot read PNG: {exc}", EXIT_USAGE) from None
        if img.dtype.kind in "ui":  # pragma: no cover - imread gives floats for PNG
            img = img / np.iinfo(img.dtype).max
        if img.ndim == 3 and img.shape[2] in (2, 4):
            img = img[..., :-1]  # drop alpha
        img = _srgb_to_linear(np.clip(img, 0.0, 1.0))  # PNGs are sRGB-encoded: back to scene-linear
    elif ext == ".exr":
        img = _oiio_read(path)
    else:
        raise CliError(f"{path}: unsupported light format {ext or '(none)'}; expected .npy (H, W, C) "
                       f"float32, .png or .exr", EXIT_USAGE)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3:
        raise CliError(f"{path}: expected a light image of shape (H, W, C), got {tuple(img.shape)}", EXIT_USAGE)
    return np.ascontiguousarray(img, dtype=np.float32)


def _oiio():
    try:
        import OpenImageIO as oiio  # noqa: N813
    except ImportError:
        return None
    return oiio


def _oiio_read(path: str) -> np.ndarray:
    oiio = _oiio()
    if oiio is None:
        raise CliError(f"{path}: reading .exr images needs OpenImageIO's Python module, which is not "
                       f"installed; give the light as a .npy (H, W, C) float32 array", EXIT_USAGE)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise CliError(f"{path}: cannot open: {oiio.geterror()}", EXIT_FAILURE)
    try:
        pixels = inp.read_image(format="float")
    finally:
        inp.close()
    if pixels is None:
        raise CliError(f"{path}: cannot read: {oiio.geterror()}", EXIT_FAILURE)
    return np.asarray(pixels, dtype=np.float32)


def cmd_relight(args, parser) -> int:
    vitrail = _vitrail()
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in _IMAGE_EXTS:
        parser.error(f"--out {args.out}: unsupported format {ext or '(none)'}; expected .npy, .png or .exr")
    if ext == ".exr" and _oiio() is None:
        raise CliError(f"{args.out}: writing .exr images needs OpenImageIO's Python module, which is not "
                       f"installed; use .npy (scene-linear float32) or .png (display)", EXIT_USAGE)
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise CliError(f"{args.out}: output folder {parent} does not exist", EXIT_FAILURE)
    _check_exists(args.ltm)
    ltm = vitrail.load(args.ltm)
    if not isinstance(ltm, vitrail.Ltm):
        raise CliError(f"{args.ltm}: a {type(ltm).__name__.lower()} file; expected an LTM", EXIT_USAGE)
    light = _read_light(args.light)
    lw, lh = ltm.geometry.light_size
    if light.shape[:2] != (lh, lw):
        raise CliError(f"{args.light}: light is {light.shape[1]}x{light.shape[0]} (W x H) but the LTM's light "
                       f"plane is {lw}x{lh}; expected shape ({lh}, {lw}, C), got {tuple(light.shape)}", EXIT_USAGE)
    if light.shape[2] not in (1, ltm.channels):
        raise CliError(f"{args.light}: {light.shape[2]} channel(s); expected 1 (white) or {ltm.channels}",
                       EXIT_USAGE)
    image = ltm.relight(light, threads=args.threads)
    if args.exposure:
        image = (image * np.float32(2.0 ** args.exposure)).astype(np.float32)
    if ext == ".npy":
        np.save(args.out, np.ascontiguousarray(image, dtype=np.float32))
    elif ext == ".png":
        import matplotlib
        matplotlib.use("Agg", force=False)
        import matplotlib.image as mpimg

        src = args.colorspace or str(ltm.metadata.get("color_space") or "Linear Rec.709")
        shown = image if image.shape[2] == 3 else np.repeat(image[:, :, :1], 3, axis=2)
        disp = vitrail.to_display(np.ascontiguousarray(shown, dtype=np.float32), src=src,
                                  display=args.display, view=args.view, threads=args.threads)
        mpimg.imsave(args.out, np.round(np.clip(disp, 0, 1) * 255).astype(np.uint8))
    else:
        oiio = _oiio()
        out = oiio.ImageOutput.create(args.out)
        spec = oiio.ImageSpec(image.shape[1], image.shape[0], image.shape[2], "float")
        if out is None or not out.open(args.out, spec) or not out.write_image(image):
            raise CliError(f"{args.out}: cannot write: {oiio.geterror()}", EXIT_FAILURE)
        out.close()
    if not args.quiet:
        print(f"wrote {args.out}: {image.shape[1]}x{image.shape[0]}, {image.shape[2]} channel(s)")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# info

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


def cmd_info(args) -> int:
    vitrail = _vitrail()
    _check_exists(args.file)
    info = vitrail.inspect(args.file)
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


# ----------------------------------------------------------------------------------------------
# parser

class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def _odd_window(text: str) -> int:
    v = _positive_int(text)
    if v % 2 == 0:
        raise argparse.ArgumentTypeError(f"the window must be a positive odd number, got {v}")
    return v


def _add_common(p: argparse.ArgumentParser, threads: bool = True) -> None:
    if threads:
        p.add_argument("--threads", type=_nonneg_int, default=0, metavar="N",
                       help="worker threads; 0 uses every core")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing on success and show no progress bar")


def build_parser() -> argparse.ArgumentParser:
    try:
        from . import __version__ as version
    except Exception:  # pragma: no cover - native module missing
        version = "unknown"
    parser = argparse.ArgumentParser(
        prog="vitrail", formatter_class=_Formatter,
        description="Recover light transport matrices (LTMs) of stained glass and relight them.\n\n"
                    "Sizes are given as W H (width then height) in pixels; arrays are float32 .npy with\n"
                    "observations (P, H_c, W_c, C), illuminations (P, H_l, W_l, C or 1), images (H, W, C).",
        epilog="exit codes: 0 success, 1 runtime failure, 2 bad usage or input, 130 cancelled (Ctrl-C).\n"
               "Run 'vitrail COMMAND --help' for each command's options.")
    parser.add_argument("--version", action="version", version=f"vitrail {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    # simulate
    p = sub.add_parser("simulate", formatter_class=_Formatter, help="simulate an acquisition of procedural glass",
                       description="Simulate a controlled acquisition: a procedural stained-glass slab (the ground-truth "
                                   "LTM), an illumination ensemble and noisy observations.\n\nWrites DIR/truth.exr, "
                                   "DIR/patterns.npy (P, H_l, W_l, 1), DIR/observations.npy (P, H_c, W_c, C) and "
                                   "DIR/manifest.json (paths relative to DIR, P, sizes, seeds), which 'vitrail recover "
                                   "--manifest' reads.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--camera", nargs=2, type=_positive_int, default=[64, 64], metavar=("W", "H"),
                   help="camera size in pixels")
    p.add_argument("--light", nargs=2, type=_positive_int, default=[32, 32], metavar=("W", "H"),
                   help="light-plane size in pixels")
    p.add_argument("--window", type=_odd_window, default=9, metavar="W",
                   help="band window width in light pixels (odd): each camera pixel sees a WxW block")
    p.add_argument("--patterns", type=_positive_int, default=105, metavar="P", help="number of illumination patterns")
    p.add_argument("--kind", choices=["gaussian", "uniform", "bernoulli", "hadamard"], default="gaussian",
                   help="illumination ensemble: i.i.d. N(0,1), U[0,1], {0,1} with p=1/2, or scrambled Hadamard rows")
    p.add_argument("--noise", type=float, default=0.01, metavar="SIGMA",
                   help="Gaussian noise std relative to the RMS of the clean observations (0.01 = 1%%; 0 = none)")
    p.add_argument("--noise-model", choices=["gaussian", "poisson_gaussian", "none"], default="gaussian",
                   help="noise model of the observations")
    p.add_argument("--material", choices=["heterogeneous", "homogeneous", "clear"], default="heterogeneous",
                   help="glass preset: varying PSFs with bubbles and corrosion, one PSF everywhere, or delta PSFs")
    p.add_argument("--channels", type=int, choices=[1, 3], default=3, help="colour channels of the glass")
    p.add_argument("--seed", type=_nonneg_int, default=0,
                   help="seed of the slab; the patterns use SEED+1 and the noise SEED+2")
    _add_common(p)

    # learn
    p = sub.add_parser("learn", formatter_class=_Formatter, help="learn a material dictionary (Algorithm 1)",
                       description="Learn a non-negative material dictionary from one or more LTMs of the same "
                                   "material (Algorithm 1: largest connected components, translations up to SHIFT, "
                                   "online dictionary learning). Atoms have unit mass; the window is the LTMs'.")
    p.add_argument("ltms", nargs="+", metavar="LTM.exr", help="LTM file(s) to learn from (banded or coded)")
    p.add_argument("--out", required=True, metavar="DICT.exr", help="dictionary file to write (OpenEXR)")
    p.add_argument("--atoms", type=_positive_int, default=256, metavar="K", help="number of atoms")
    p.add_argument("--shift", type=_nonneg_int, default=1, metavar="DELTA",
                   help="training translations in [-DELTA, DELTA]^2 light pixels (delta of eq. 11)")
    p.add_argument("--material", default="", metavar="NAME", help="material name stored in the dictionary")
    p.add_argument("--epochs", type=_positive_int, default=10, metavar="N",
                   help="maximum epochs (stops earlier once converged)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="seed of atom initialisation and subsampling")
    p.add_argument("--threshold", type=float, default=0.02,
                   help="relative threshold of the connected-component extraction")
    p.add_argument("--epsilon", type=float, default=0.05,
                   help="relative residual target of the l1 coding step")
    _add_common(p)

    # recover
    p = sub.add_parser("recover", formatter_class=_Formatter, help="recover an LTM from observations",
                       description="Recover an LTM from P observation/illumination pairs.\n\nWithout --dictionary: "
                                   "eq. (7), exact non-negative least squares per pixel and channel (banded LTM).\n"
                                   "With --dictionary: sparse recovery in the material dictionary, eqs. (10)-(12) "
                                   "(coded LTM, window W + 2*SHIFT).\n\nGive the arrays with --observations and "
                                   "--illuminations, or a 'vitrail simulate' manifest with --manifest. Camera and light "
                                   "sizes default to the arrays' (or the manifest's) and are checked when given. "
                                   "Ctrl-C cancels (exit 130, no output written).")
    src = p.add_argument_group("input")
    src.add_argument("--observations", metavar="Y.npy", help="observations, float32 (P, H_c, W_c, C), scene-linear")
    src.add_argument("--illuminations", metavar="L.npy",
                     help="illuminations, float32 (P, H_l, W_l, C) or (P, H_l, W_l, 1) for white light")
    src.add_argument("--manifest", metavar="MANIFEST.json",
                     help="a 'vitrail simulate' manifest instead of the arrays and sizes")
    src.add_argument("--camera", nargs=2, type=_positive_int, metavar=("W", "H"),
                     help="camera size in pixels (default: from the observations)")
    src.add_argument("--light", nargs=2, type=_positive_int, metavar=("W", "H"),
                     help="light-plane size in pixels (default: from the illuminations)")
    src.add_argument("--window", type=_odd_window, metavar="W",
                     help="band window width in light pixels, odd (default: the manifest's, the dictionary's, else 9)")
    p.add_argument("--out", required=True, metavar="LTM.exr", help="LTM file to write (OpenEXR, atomic save)")
    p.add_argument("--compression", choices=["zip", "zips", "piz", "rle", "none"], default="zip",
                   help="lossless OpenEXR compression")
    sp = p.add_argument_group("sparse recovery (needs --dictionary)")
    sp.add_argument("--dictionary", metavar="DICT.exr",
                    help="material dictionary (from 'vitrail learn', or a coded LTM file's dictionary)")
    sp.add_argument("--mu", metavar="auto|unbounded|NUMBER",
                    help="l1 radius of eq. (10), bounding each pixel's transmittance: 'auto' caps only outlier rows "
                         "(above the 99th percentile), 'unbounded' imposes no cap, a number caps every row "
                         "(default: auto)")
    sp.add_argument("--mu-scale", type=float, metavar="S",
                    help="with --mu auto, cap at S times the 99th percentile (default: 1)")
    sp.add_argument("--shift", type=_nonneg_int, metavar="DELTA",
                    help="delta of eq. (11): window translations in [-DELTA, DELTA]^2 light pixels (default: 1)")
    sp.add_argument("--shift-mode", choices=["auto", "joint", "average"],
                    help="combine translations jointly or by averaging; auto picks joint when P exceeds the "
                         "material's support cells (default: auto)")
    sp.add_argument("--coupled", action="store_true",
                    help="eq. (12): three codes per output channel over the stacked RGB window")
    _add_common(p)

    # relight
    p = sub.add_parser("relight", formatter_class=_Formatter, help="relight an LTM under a light image",
                       description="Relight an LTM: y = T l.\n\nThe light is a scene-linear .npy float32 array "
                                   "(H_l, W_l, C) or (H_l, W_l, 1) (white), a .png (sRGB-decoded to linear) or, with "
                                   "OpenImageIO's Python module, an .exr. The output is .npy (scene-linear float32 "
                                   "(H_c, W_c, C)), .png (a display preview through OCIO: --display/--view) or .exr "
                                   "(needs OpenImageIO).")
    p.add_argument("ltm", metavar="LTM.exr", help="LTM file (banded or coded)")
    p.add_argument("--light", required=True, metavar="LIGHT", help="light image: .npy, .png or .exr")
    p.add_argument("--out", required=True, metavar="OUT", help="output image: .npy, .png or .exr")
    p.add_argument("--exposure", type=float, default=0.0, metavar="STOPS",
                   help="exposure in stops: the relit image is multiplied by 2**STOPS (every output format)")
    p.add_argument("--display", default="sRGB", help="OCIO display of the .png preview")
    p.add_argument("--view", default="Standard", help="OCIO view of the .png preview")
    p.add_argument("--colorspace", metavar="NAME",
                   help="colour space of the relit image for the .png preview (default: the LTM's, else "
                        "'Linear Rec.709')")
    _add_common(p)

    # info
    p = sub.add_parser("info", formatter_class=_Formatter, help="describe an LTM or dictionary file",
                       description="Print the headers of an LTM or dictionary file (only headers are read): kind, "
                                   "sizes, window, atoms, terms, colour space, metadata, parts and bytes.")
    p.add_argument("file", metavar="FILE.exr", help="LTM or dictionary file")
    p.add_argument("--json", action="store_true", help="print everything vitrail.inspect reports as JSON")
    p.add_argument("--attributes", action="store_true", help="also list every raw vitrail: attribute")
    return parser


# ----------------------------------------------------------------------------------------------
# main

def main(argv: Optional[Sequence[str]] = None) -> int:
    """Runs the command line; returns the exit code (never calls sys.exit)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error (argparse printed it)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    cmd = args.command
    subparser = parser._subparsers._group_actions[0].choices[cmd]  # noqa: SLF001
    try:
        vitrail = _vitrail()
    except ImportError as exc:
        print(f"vitrail {cmd}: error: cannot import the vitrail module: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    try:
        if cmd == "simulate":
            return cmd_simulate(args)
        if cmd == "learn":
            return cmd_learn(args)
        if cmd == "recover":
            return cmd_recover(args, subparser)
        if cmd == "relight":
            return cmd_relight(args, subparser)
        if cmd == "info":
            return cmd_info(args)
        raise CliError(f"unknown command {cmd!r}")  # pragma: no cover
    except SystemExit as exc:  # subparser.error() inside a command
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    except CliError as exc:
        print(f"vitrail {cmd}: error: {exc}", file=sys.stderr)
        return exc.code
    except (KeyboardInterrupt, vitrail.Cancelled):
        print(f"\nvitrail {cmd}: error: cancelled; no output written", file=sys.stderr)
        return EXIT_CANCELLED
    except ValueError as exc:
        print(f"vitrail {cmd}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (vitrail.Error, OSError) as exc:
        print(f"vitrail {cmd}: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
