"""The ``vitrail`` command line: a thin layer over the :mod:`vitrail` module.

Subcommands::

    vitrail simulate --out DIR            simulated acquisition: truth.exr, patterns.npy, observations.npy
    vitrail learn LTM.exr ... --out D.exr  a material dictionary (Algorithm 1)
    vitrail recover ... --out ltm.exr     eq. (7), or eqs. (10)-(12) with --dictionary
    vitrail recover --manifest capture.toml -o ltm.exr [--tile N]   from a folder of images
    vitrail relight LTM.exr --light l.exr --out out.exr [--colorspace ACEScg] [--preview p.png]
    vitrail info FILE [--json]            the headers of an LTM, dictionary or image file
    vitrail manifest init FOLDER --observations 'obs_*.exr' --illuminations 'light_*.exr'
    vitrail manifest check capture.toml   every problem of a capture manifest and its files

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


def _save_ltm(ltm, path: str, compression: str, color_space: Optional[str] = None) -> None:
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CliError(f"{path}: output folder {parent} does not exist", EXIT_FAILURE)
    ltm.save(path, compression=compression, color_space=color_space)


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


def _is_simulation_manifest(path: str) -> bool:
    """True for a 'vitrail simulate' manifest (JSON naming .npy arrays), False for a capture manifest."""
    if not path.lower().endswith(".json") or not os.path.isfile(path):
        return False
    try:
        with open(path, encoding="utf-8") as f:
            m = json.load(f)
    except (OSError, ValueError):
        return False
    if not isinstance(m, dict):
        return False
    if m.get("format") == MANIFEST_FORMAT:
        return True
    obs = m.get("observations")
    return m.get("format") is None and isinstance(obs, str) and obs.lower().endswith(".npy")


def _manifest_problems(text: str) -> str:
    """The library's 'invalid capture manifest' message: one problem on one line, several listed."""
    lines = [line for line in str(text).splitlines() if line.strip()]
    if lines and lines[0].startswith(("invalid capture manifest", "cannot read the")):
        lines = lines[1:]
        if len(lines) == 1:
            return lines[0]
        return f"{len(lines)} problems:\n  " + "\n  ".join(lines)
    return str(text)


def _load_capture(path: str, check: bool = True):
    """A capture manifest (TOML/JSON), its problems turned into one CliError naming the files."""
    vitrail = _vitrail()
    _check_exists(path)
    try:
        return vitrail.load_manifest(path, check=check)
    except vitrail.FormatError as exc:
        raise CliError(_manifest_problems(str(exc)), EXIT_FAILURE) from None


class _Inputs:
    """What recovery reads: two stacks (arrays, or file-backed sources read region by region) and
    the geometry. Built apart from the recovery call so that any input feeds either path."""

    def __init__(self, observations, illuminations, camera, light, window, affine=None, color_space=None,
                 what="", skipped=()):
        self.observations, self.illuminations = observations, illuminations
        self.camera, self.light, self.window, self.affine = camera, light, window, affine
        self.color_space, self.what, self.skipped = color_space, what, list(skipped)

    @property
    def frames(self) -> int:
        Y = self.observations
        return int(Y.shape[0]) if isinstance(Y, np.ndarray) else int(Y.frames)

    def geometry(self):
        vitrail = _vitrail()
        kwargs = {} if self.affine is None else {"affine": list(self.affine)}
        return vitrail.BandGeometry(camera_size=self.camera, light_size=self.light, window=self.window, **kwargs)


def _inputs_from_arrays(obs_path, ill_path, camera, light, window) -> _Inputs:
    Y = _stack(obs_path, "observations", camera, "the camera (--camera W H)")
    L = _stack(ill_path, "illuminations", light, "the light plane (--light W H)")
    if Y.shape[0] != L.shape[0]:
        raise CliError(f"{obs_path}, {ill_path}: {Y.shape[0]} observation(s) but {L.shape[0]} "
                       f"illumination(s); each observation needs its illumination", EXIT_USAGE)
    if L.shape[3] not in (1, Y.shape[3]):
        raise CliError(f"{ill_path}: {L.shape[3]} light channel(s) but the observations have {Y.shape[3]}; "
                       f"expected 1 (white light) or {Y.shape[3]}", EXIT_USAGE)
    camera = camera or (Y.shape[2], Y.shape[1])
    light = light or (L.shape[2], L.shape[1])
    return _Inputs(Y, L, camera, light, window, what=f"{obs_path}, {ill_path}")


def _inputs_from_simulation(path, camera, light, window) -> _Inputs:
    m = _read_manifest(path)
    base = os.path.dirname(os.path.abspath(path))
    try:
        if camera is None and m.get("camera_size") is not None:
            camera = _size(m["camera_size"])
        if light is None and m.get("light_size") is not None:
            light = _size(m["light_size"])
        if window is None and m.get("window") is not None:
            window = int(m["window"])
    except (TypeError, ValueError, IndexError):
        raise CliError(f"{path}: camera_size/light_size must be [W, H] and window an integer") from None
    return _inputs_from_arrays(os.path.join(base, m["observations"]), os.path.join(base, m["illuminations"]),
                               camera, light, window)


def _inputs_from_capture(path, camera, light, window) -> _Inputs:
    m = _load_capture(path)
    g = m.geometry
    for flag, given, have, name in (("--camera", camera, g.camera_size, "camera_size"),
                                    ("--light", light, g.light_size, "light_size")):
        if given is not None and tuple(given) != tuple(have):
            raise CliError(f"{path}: geometry.{name} is {have[0]}x{have[1]} but {flag} is {given[0]}x{given[1]}; "
                           f"leave {flag} out to use the manifest's", EXIT_USAGE)
    affine = list(g.affine) if g.affine is not None else None
    src = _Inputs(m.observations, m.illuminations, tuple(g.camera_size), tuple(g.light_size),
                  window if window is not None else int(g.window), affine=affine, color_space=m.working_space,
                  what=path, skipped=m.skipped)
    src.manifest = m
    return src


def _recovery_options(args, D, mu) -> dict:
    if D is None:
        return {}
    return dict(mu=None if mu == "unbounded" else mu, shift=1 if args.shift is None else args.shift,
                shift_mode=args.shift_mode or "auto", coupled=args.coupled,
                mu_scale=1.0 if args.mu_scale is None else args.mu_scale)


def _recover_in_memory(inputs: _Inputs, g, D, options: dict, args):
    """Reads both stacks whole (readRegion over the full image), then eq. (7) or eqs. (10)-(12)."""
    vitrail = _vitrail()
    Y, L = inputs.observations, inputs.illuminations
    if not isinstance(Y, np.ndarray):
        with _Progress("read images", not args.quiet) as bar:
            Y, L = inputs.manifest.read_stacks(threads=args.threads, progress=bar)
        if L.shape[3] not in (1, Y.shape[3]):
            raise CliError(f"{inputs.what}: the illuminations have {L.shape[3]} channel(s) but the observations "
                           f"{Y.shape[3]}; expected 1 (white light) or {Y.shape[3]}", EXIT_USAGE)
    with _Progress("recover", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if D is None:
            ltm = vitrail.recover_banded(Y, L, g, threads=args.threads, progress=bar)
        else:
            opts = dict(options)
            ltm = vitrail.recover_sparse(Y, L, g, D, opts.pop("mu"), opts.pop("shift"), threads=args.threads,
                                         progress=bar, **opts)
    _report_warnings("recover", caught)
    if inputs.color_space:
        ltm.set_metadata("color_space", inputs.color_space)
    _save_ltm(ltm, args.out, args.compression, inputs.color_space)
    return ltm.kind, ltm.channels, ltm.geometry.window, ltm.metadata


def _recover_tiled(inputs: _Inputs, g, D, options: dict, args):
    """Tile by tile through vitrail.recover_tiled: only each tile's region of every frame is read."""
    vitrail = _vitrail()
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise CliError(f"{args.out}: output folder {parent} does not exist", EXIT_FAILURE)
    extra = dict(options)
    if inputs.color_space:
        extra["color_space"] = inputs.color_space
    with _Progress("recover", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = vitrail.recover_tiled(inputs.observations, inputs.illuminations, g, args.out,
                                       method="banded" if D is None else "sparse", dictionary=D, tile=args.tile,
                                       resume=args.resume, threads=args.threads, progress=bar,
                                       compression=args.compression, **extra)
    _report_warnings("recover", caught)
    info = vitrail.inspect(args.out)
    if not args.quiet and report.get("tiles_reused"):
        print(f"resumed: {report['tiles_reused']} of {report['tiles']} tile(s) reused from the previous run")
    return info.get("kind"), info.get("channels"), info.get("window"), report.get("metadata", {})


def cmd_recover(args, parser) -> int:
    vitrail = _vitrail()
    camera, light, window = _size(args.camera), _size(args.light), args.window
    method = args.method or ("sparse" if args.dictionary else "banded")
    if method == "sparse" and not args.dictionary:
        parser.error("--method sparse needs --dictionary (a material dictionary from 'vitrail learn')")
    if method == "banded" and args.dictionary:
        parser.error("--method banded takes no --dictionary (did you mean --method sparse?)")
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
    if args.manifest and (args.observations or args.illuminations):
        parser.error("give either --manifest or --observations/--illuminations, not both")
    if not args.manifest and (not args.observations or not args.illuminations):
        parser.error("give --observations and --illuminations (or --manifest)")

    D = None
    if args.dictionary:
        _check_exists(args.dictionary)
        D = vitrail.load_dictionary_exr(args.dictionary)

    # Inputs first (arrays, or file-backed sources of a capture manifest), recovery after.
    if not args.manifest:
        inputs = _inputs_from_arrays(args.observations, args.illuminations, camera, light, window)
    elif _is_simulation_manifest(args.manifest):
        inputs = _inputs_from_simulation(args.manifest, camera, light, window)
    else:
        inputs = _inputs_from_capture(args.manifest, camera, light, window)
    if D is not None:
        if inputs.window is None:
            inputs.window = int(D.window)
        elif inputs.window != int(D.window):
            if window is not None:
                raise CliError(f"{args.dictionary}: atoms are {D.window}x{D.window} but --window is {window}; "
                               f"the window must be the dictionary's", EXIT_USAGE)
            print(f"vitrail recover: warning: {args.manifest}: window {inputs.window} replaced by the "
                  f"dictionary's, {D.window}", file=sys.stderr)
            inputs.window = int(D.window)
    if inputs.window is None:
        inputs.window = 9
    g = inputs.geometry()
    options = _recovery_options(args, D, mu)
    if args.tile:
        kind, channels, win, md = _recover_tiled(inputs, g, D, options, args)
    else:
        kind, channels, win, md = _recover_in_memory(inputs, g, D, options, args)
    if not args.quiet:
        how = "eq. (7)" if D is None else f"{md.get('method', 'sparse')}"
        cam, lig = inputs.camera, inputs.light
        space = f", colour space {inputs.color_space}" if inputs.color_space else ""
        print(f"wrote {args.out}: {kind} LTM, camera {cam[0]}x{cam[1]}, light {lig[0]}x{lig[1]}, "
              f"window {win}, {channels} channel(s), P={inputs.frames}, {how}{space}")
        if inputs.skipped:
            print(f"skipped {len(inputs.skipped)} pair(s): " +
                  "; ".join(f"pairs[{i}] ({reason})" for i, reason in inputs.skipped))
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# manifest

def cmd_manifest(args, parser) -> int:
    vitrail = _vitrail()
    if args.manifest_command == "init":
        folder = args.folder
        if not os.path.isdir(folder):
            raise CliError(f"{folder}: no such folder", EXIT_FAILURE)
        out = args.out or os.path.join(folder, "capture.toml")
        if not out.lower().endswith((".toml", ".json")):
            parser.error(f"--out {out}: the manifest must end in .toml or .json")
        if os.path.exists(out) and not args.force:
            raise CliError(f"{out}: already exists; pass --force to replace it", EXIT_USAGE)
        ev = None
        if args.ev:
            try:
                ev = [float(x) for x in args.ev.replace(",", " ").split()]
            except ValueError:
                raise CliError(f"--ev: expected numbers separated by commas, got {args.ev!r}") from None
        if ev and not args.bracket:
            parser.error("--ev needs --bracket N (the number of exposures in each bracket)")
        if args.bracket and ev and len(ev) != args.bracket:
            parser.error(f"--ev: {len(ev)} value(s) for brackets of {args.bracket} exposures")
        m = vitrail.init_manifest(folder, observations=args.observations, illuminations=args.illuminations,
                                  working_space=args.working_space, observation_colorspace=args.observation_colorspace,
                                  illumination_colorspace=args.illumination_colorspace, window=args.window,
                                  bracket=args.bracket or 0, ev=ev)
        problems = m.check()
        if problems:
            raise CliError(_manifest_problems("invalid capture manifest:\n" + "\n".join(problems)), EXIT_FAILURE)
        m.save(out)
        if not args.quiet:
            g = m.geometry
            print(f"wrote {out}: {m.frames} pair(s), camera {g.camera_size[0]}x{g.camera_size[1]}, light "
                  f"{g.light_size[0]}x{g.light_size[1]}, window {g.window}, working space {m.working_space}")
        return EXIT_OK
    # check
    m = _load_capture(args.manifest, check=False)
    problems = m.check()
    if problems:
        raise CliError(_manifest_problems("invalid capture manifest:\n" + "\n".join(problems)), EXIT_FAILURE)
    if not args.quiet:
        g = m.geometry
        obs, ill = m.observations, m.illuminations
        brackets = sum(1 for p in m.pairs if not p["skip"] and p["observation"]["bracket"])
        print(f"{args.manifest}: ok")
        print(f"  pairs          {m.frames} used of {len(m.pairs)}" + (f", {brackets} bracketed" if brackets else ""))
        print(f"  camera         {g.camera_size[0]}x{g.camera_size[1]}, {obs.channels} channel(s)")
        print(f"  light          {g.light_size[0]}x{g.light_size[1]}, {ill.channels} channel(s)")
        print(f"  window         {g.window}" + (f", affine {list(g.affine)}" if g.affine is not None else ""))
        print(f"  working space  {m.working_space}")
        for i, reason in m.skipped:
            print(f"  skipped        pairs[{i}]: {reason}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# relight

_FLOAT_EXTS = (".exr", ".tif", ".tiff", ".hdr")
_PREVIEW_EXTS = (".png", ".jpg", ".jpeg")
_IMAGE_EXTS = (".npy",) + _FLOAT_EXTS + _PREVIEW_EXTS


def _convert(image: np.ndarray, src: str, dst: str) -> np.ndarray:
    """image (H, W, C) from colour space src to dst through OCIO; grey (C = 1) as R = G = B."""
    vitrail = _vitrail()
    cfg = vitrail.ColorConfig()
    if cfg.canonical_name(src) == cfg.canonical_name(dst):
        return image
    if image.shape[2] == 1:
        rgb = np.repeat(image, 3, axis=2)
        return np.ascontiguousarray(vitrail.convert_colorspace(rgb, src, dst).mean(axis=2, keepdims=True),
                                    dtype=np.float32)
    return vitrail.convert_colorspace(np.ascontiguousarray(image, dtype=np.float32), src, dst)


def _read_light(path: str, colorspace: Optional[str], target: str) -> np.ndarray:
    """A light image in the LTM's colour space: .npy as it is (in `colorspace`, if given), any image
    file OpenImageIO reads converted from its colour space (`colorspace`, else the OCIO file rules)."""
    vitrail = _vitrail()
    _check_exists(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        img = _load_npy(path, "light image")
        src = colorspace
    else:
        img = vitrail.read_image(path)
        if img.shape[2] in (2, 4):
            img = img[:, :, :-1]  # drop alpha
        elif img.shape[2] > 4:
            img = img[:, :, :3]
        src = colorspace or vitrail.ColorConfig().color_space_from_filepath(path)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3:
        raise CliError(f"{path}: expected a light image of shape (H, W, C), got {tuple(img.shape)}", EXIT_USAGE)
    img = np.ascontiguousarray(img, dtype=np.float32)
    if src and img.shape[2] in (1, 3):
        img = _convert(img, src, target)
    return img


def _write_relit(vitrail, image: np.ndarray, path: str, space: str, args) -> None:
    ext = os.path.splitext(path)[1].lower()
    shown = np.ascontiguousarray(image, dtype=np.float32)
    if ext == ".npy":
        np.save(path, shown)
    elif ext in _FLOAT_EXTS:
        vitrail.write_image(path, shown, colorspace=space)
    else:
        vitrail.write_preview(shown, path, colorspace=space, display=args.display, view=args.view)


def cmd_relight(args, parser) -> int:
    vitrail = _vitrail()
    for flag, out in (("--out", args.out), ("--preview", args.preview)):
        if out is None:
            continue
        ext = os.path.splitext(out)[1].lower()
        allowed = _IMAGE_EXTS if flag == "--out" else _PREVIEW_EXTS
        if ext not in allowed:
            parser.error(f"{flag} {out}: unsupported format {ext or '(none)'}; expected {', '.join(allowed)}")
        parent = os.path.dirname(os.path.abspath(out))
        if not os.path.isdir(parent):
            raise CliError(f"{out}: output folder {parent} does not exist", EXIT_FAILURE)
    _check_exists(args.ltm)
    ltm = vitrail.load(args.ltm)
    if not isinstance(ltm, vitrail.Ltm):
        raise CliError(f"{args.ltm}: a {type(ltm).__name__.lower()} file; expected an LTM", EXIT_USAGE)
    ltm_space = ltm.color_space
    cfg = vitrail.ColorConfig()
    for flag, name in (("--colorspace", args.colorspace), ("--light-colorspace", args.light_colorspace)):
        if name and not cfg.has_color_space(name):
            raise CliError(f"{flag}: unknown colour space {name!r}; known: {', '.join(cfg.color_spaces)}", EXIT_USAGE)
    light = _read_light(args.light, args.light_colorspace, ltm_space)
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
    space = args.colorspace or ltm_space
    if image.shape[2] in (1, 3):
        image = _convert(image, ltm_space, space)
    _write_relit(vitrail, image, args.out, space, args)
    if args.preview:
        _write_relit(vitrail, image, args.preview, space, args)
    if not args.quiet:
        extra = f" and preview {args.preview}" if args.preview else ""
        print(f"wrote {args.out}{extra}: {image.shape[1]}x{image.shape[0]}, {image.shape[2]} channel(s), "
              f"colour space {space}")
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


def cmd_info(args) -> int:
    vitrail = _vitrail()
    _check_exists(args.file)
    if not args.file.lower().endswith(".exr"):
        return _image_info(args, vitrail.image_info(args.file))
    try:
        info = vitrail.inspect(args.file)
    except vitrail.FormatError as exc:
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


# ----------------------------------------------------------------------------------------------
# parser

class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Appends "(default: X)" unless the help already says what the default is, or there is none."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None:
            return text
        return super()._get_help_string(action)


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
                                   "(coded LTM, window W + 2*SHIFT).\n\nInput: a capture manifest (TOML or JSON "
                                   "listing image files: EXR, TIFF, PNG, JPEG, HDR; exposure brackets are merged and "
                                   "every frame converted into the manifest's working colour space, which the LTM "
                                   "records; see docs/capture_manifest.md and 'vitrail manifest init'), a 'vitrail "
                                   "simulate' manifest.json, or .npy arrays with --observations and --illuminations. "
                                   "Camera and light sizes default to the manifest's (or the arrays') and are checked "
                                   "when given.\n\nWith --tile N the recovery runs tile by tile, reading only each "
                                   "tile's region of every image (memory bounded by N, not by the camera) and can "
                                   "resume an interrupted run. Ctrl-C cancels (exit 130, no output written).\n\n"
                                   "example:\n  vitrail manifest init shots/ --observations 'obs_*.exr' "
                                   "--illuminations 'light_*.exr'\n  vitrail recover --manifest shots/capture.toml "
                                   "-o window.exr")
    src = p.add_argument_group("input")
    src.add_argument("--observations", metavar="Y.npy", help="observations, float32 (P, H_c, W_c, C), scene-linear")
    src.add_argument("--illuminations", metavar="L.npy",
                     help="illuminations, float32 (P, H_l, W_l, C) or (P, H_l, W_l, 1) for white light")
    src.add_argument("--manifest", metavar="MANIFEST",
                     help="a capture manifest (.toml or .json listing image files) or a 'vitrail simulate' "
                          "manifest.json, instead of the arrays and sizes")
    src.add_argument("--camera", nargs=2, type=_positive_int, metavar=("W", "H"),
                     help="camera size in pixels (default: from the observations)")
    src.add_argument("--light", nargs=2, type=_positive_int, metavar=("W", "H"),
                     help="light-plane size in pixels (default: from the illuminations)")
    src.add_argument("--window", type=_odd_window, metavar="W",
                     help="band window width in light pixels, odd (default: the manifest's, the dictionary's, else 9)")
    p.add_argument("-o", "--out", required=True, metavar="LTM.exr", help="LTM file to write (OpenEXR, atomic save)")
    p.add_argument("--compression", choices=["zip", "zips", "piz", "rle", "none"], default="zip",
                   help="lossless OpenEXR compression")
    p.add_argument("--method", choices=["banded", "sparse"],
                   help="banded: eq. (7), needs P > window^2 pairs; sparse: eqs. (10)-(12) in --dictionary, works "
                        "with fewer pairs (default: sparse when --dictionary is given, else banded)")
    tl = p.add_argument_group("out-of-core recovery")
    tl.add_argument("--tile", type=_positive_int, metavar="N",
                    help="recover tile by tile, N x N camera pixels each, reading only what each tile needs "
                         "(default: read every image whole into memory)")
    tl.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                    help="with --tile, reuse the finished tiles of an interrupted run (kept in OUT.partial)")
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
                       description="Relight an LTM: y = T l.\n\nThe light is a .npy float32 array (H_l, W_l, C) "
                                   "or (H_l, W_l, 1) (white), taken to be in the LTM's colour space, or any image file "
                                   "(EXR, HDR, TIFF, PNG, JPEG, ...) converted through OCIO from its colour space "
                                   "(--light-colorspace, else the config's file rules: EXR/HDR scene-linear, PNG/JPEG "
                                   "sRGB) into the LTM's (recorded in the LTM file). The relit image is converted into "
                                   "--colorspace and written as .npy (float32 (H_c, W_c, C)), .exr/.tif/.hdr (float, "
                                   "colour space recorded) or .png/.jpg (an 8-bit preview through the OCIO "
                                   "--display/--view); --preview adds such a preview beside a float output.")
    p.add_argument("ltm", metavar="LTM.exr", help="LTM file (banded or coded)")
    p.add_argument("--light", required=True, metavar="LIGHT", help="light image: .npy, .png or .exr")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="output image: .npy, .exr, .tif, .hdr, .png or .jpg")
    p.add_argument("--preview", metavar="PREVIEW.png", help="also write an 8-bit display preview (.png or .jpg)")
    p.add_argument("--exposure", type=float, default=0.0, metavar="STOPS",
                   help="exposure in stops: the relit image is multiplied by 2**STOPS (every output format)")
    p.add_argument("--display", default="sRGB", help="OCIO display of previews (sRGB, Display P3)")
    p.add_argument("--view", default="Standard", help="OCIO view of previews (Standard, ACES 1.0 SDR-video, Raw)")
    p.add_argument("--colorspace", metavar="NAME",
                   help="OCIO colour space to relight into, e.g. 'ACEScg' or 'Linear Rec.2020' (default: the LTM's, "
                        "as recorded in its file, else 'Linear Rec.709')")
    p.add_argument("--light-colorspace", metavar="NAME",
                   help="colour space of the light image (default: the OCIO file rules for image files; for .npy, "
                        "the LTM's)")
    _add_common(p)

    # info
    p = sub.add_parser("info", formatter_class=_Formatter, help="describe an LTM, dictionary or image file",
                       description="Print the headers of an LTM or dictionary file (only headers are read): kind, "
                                   "sizes, window, atoms, terms, colour space, metadata, parts and bytes. For any "
                                   "other image file (EXR, TIFF, PNG, JPEG, HDR, ...): format, size, channels, pixel "
                                   "type, tiles, colour space and EXIF exposure.")
    p.add_argument("file", metavar="FILE", help="LTM, dictionary or image file")
    p.add_argument("--json", action="store_true", help="print everything vitrail.inspect reports as JSON")
    p.add_argument("--attributes", action="store_true", help="also list every raw vitrail: attribute")

    # manifest
    p = sub.add_parser("manifest", formatter_class=_Formatter, help="write or check a capture manifest",
                       description="Capture manifests list the image files of an acquisition (docs/capture_manifest.md)."
                                   "\n\n  vitrail manifest init FOLDER --observations 'obs_*.exr' --illuminations "
                                   "'light_*.exr'\n  vitrail manifest check FOLDER/capture.toml")
    msub = p.add_subparsers(dest="manifest_command", metavar="ACTION", required=True)
    q = msub.add_parser("init", formatter_class=_Formatter, help="write a manifest for a folder of images",
                        description="Write a capture manifest for the images of FOLDER named by glob patterns, paired "
                                    "in natural order (obs_2 before obs_10). Sizes come from the first files; colour "
                                    "spaces default to the OCIO file rules (EXR/HDR scene-linear, PNG/JPEG sRGB). "
                                    "Every file's header is checked before anything is written.")
    q.add_argument("folder", metavar="FOLDER", help="folder holding the images (patterns are relative to it)")
    q.add_argument("--observations", default="obs_*", metavar="GLOB",
                   help="pattern of the observation images ('/' matches folders, e.g. 'obs/*.exr')")
    q.add_argument("--illuminations", default="light_*", metavar="GLOB", help="pattern of the illumination images")
    q.add_argument("-o", "--out", metavar="MANIFEST", help="manifest to write, .toml or .json (default: FOLDER/capture.toml)")
    q.add_argument("--window", type=_odd_window, default=9, metavar="W", help="band window width in light pixels (odd)")
    q.add_argument("--working-space", metavar="NAME",
                   help="OCIO colour space the frames are converted into (default: the config's scene_linear, "
                        "'Linear Rec.709')")
    q.add_argument("--observation-colorspace", metavar="NAME",
                   help="colour space of every observation file (default: the OCIO file rules)")
    q.add_argument("--illumination-colorspace", metavar="NAME",
                   help="colour space of every illumination file (default: the OCIO file rules)")
    q.add_argument("--bracket", type=_positive_int, metavar="N",
                   help="every N consecutive observation files are one exposure bracket (merged into one HDR frame)")
    q.add_argument("--ev", metavar="EV,EV,...",
                   help="with --bracket, the exposure of each file of a bracket in stops, e.g. '-4,-2,0,2,4' "
                        "(default: each file's EXIF ExposureTime)")
    q.add_argument("--force", action="store_true", help="replace an existing manifest")
    q.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    q = msub.add_parser("check", formatter_class=_Formatter, help="check a manifest and every file it names",
                        description="Read a capture manifest and every file's header; list every problem (missing "
                                    "files, sizes, channels, exposures, colour spaces), each naming the file. Exit 0 if "
                                    "the manifest is usable, 1 otherwise.")
    q.add_argument("manifest", metavar="MANIFEST", help="capture manifest (.toml or .json)")
    q.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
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
        if cmd == "manifest":
            return cmd_manifest(args, subparser._subparsers._group_actions[0].choices[args.manifest_command])  # noqa: SLF001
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
