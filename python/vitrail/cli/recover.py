"""``vitrail recover``: an LTM from observation/illumination pairs, eq. (7) or, with a dictionary,
eqs. (10)-(12); in memory or tile by tile (--tile).

In order: the options (add_parser, _parse_mu), what a run does (run), the inputs it reads (_Inputs,
_inputs_from_*) and the two recovery paths (_recover_in_memory, _recover_tiled)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from typing import Optional

import numpy as np

from ._args import Formatter, add_common, nonneg_int, odd_window, positive_int, size
from ._errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, CliError
from ._files import MANIFEST_FORMAT, check_exists, check_output_folder, load_capture, load_stack, save_ltm
from ._progress import Progress, report_warnings


# ----------------------------------------------------------------------------------------------
# options

def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "recover", formatter_class=Formatter, help="recover an LTM from observations",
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
    src.add_argument("--camera", nargs=2, type=positive_int, metavar=("W", "H"),
                     help="camera size in pixels (default: from the observations)")
    src.add_argument("--light", nargs=2, type=positive_int, metavar=("W", "H"),
                     help="light-plane size in pixels (default: from the illuminations)")
    src.add_argument("--window", type=odd_window, metavar="W",
                     help="band window width in light pixels, odd (default: the manifest's, the dictionary's, else 9)")
    p.add_argument("-o", "--out", required=True, metavar="LTM.exr", help="LTM file to write (OpenEXR, atomic save)")
    p.add_argument("--compression", choices=["zip", "zips", "piz", "rle", "none"], default="zip",
                   help="lossless OpenEXR compression")
    p.add_argument("--method", choices=["banded", "sparse"],
                   help="banded: eq. (7), needs P > window^2 pairs; sparse: eqs. (10)-(12) in --dictionary, works "
                        "with fewer pairs (default: sparse when --dictionary is given, else banded)")
    p.add_argument("--saturation", metavar="auto|none|LEVEL", default="auto",
                   help="observations at or above LEVEL are left out of their pixel's fit (clipped values say "
                        "only 'at least this'); auto finds a clip in the stack (its maximum, when at least 0.1%% "
                        "of the values equal it), none uses every value (default: auto)")
    tl = p.add_argument_group("out-of-core recovery")
    tl.add_argument("--tile", type=positive_int, metavar="N",
                    help="recover tile by tile, N x N camera pixels each, reading only what each tile needs "
                         "(default: read every image whole into memory)")
    tl.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                    help="with --tile, reuse the finished tiles of an interrupted run (kept in OUT.partial)")
    tl.add_argument("--scheduler", metavar="tcp://HOST:PORT|local:N",
                    help="compute the tiles on a Dask cluster, one task per tile: the address of a running "
                         "'dask scheduler', or local:N for N worker processes on this machine. Inputs, OUT's "
                         "folder and OUT.partial must be on storage every worker shares (default tile: 256)")
    sp = p.add_argument_group("sparse recovery (needs --dictionary)")
    sp.add_argument("--dictionary", metavar="DICT.exr",
                    help="material dictionary (from 'vitrail learn', or a coded LTM file's dictionary)")
    sp.add_argument("--mu", metavar="auto|unbounded|NUMBER",
                    help="l1 radius of eq. (10), bounding each pixel's transmittance: 'auto' caps only outlier rows "
                         "(above the 99th percentile), 'unbounded' imposes no cap, a number caps every row "
                         "(default: auto)")
    sp.add_argument("--mu-scale", type=float, metavar="S",
                    help="with --mu auto, cap at S times the 99th percentile (default: 1)")
    sp.add_argument("--shift", type=nonneg_int, metavar="DELTA",
                    help="delta of eq. (11): window translations in [-DELTA, DELTA]^2 light pixels (default: 1)")
    sp.add_argument("--shift-mode", choices=["auto", "joint", "average"],
                    help="combine translations jointly or by averaging; auto picks joint when P exceeds the "
                         "material's support cells (default: auto)")
    sp.add_argument("--coupled", action="store_true",
                    help="eq. (12): three codes per output channel over the stacked RGB window")
    sp.add_argument("--ensemble", type=_ensemble_arg, metavar="N|auto",
                    help="average N recoveries, each from a random 90%% of the frames (bagging: for few "
                         "patterns; N times the cost; in memory only, not with --tile); 0: one recovery "
                         "(default: auto, 16 when 3P < window^2 in memory, one recovery a tile with --tile)")
    add_common(p)
    p.set_defaults(func=run, parser=p)


def _ensemble_arg(text: str):
    """--ensemble: 'auto' or a member count >= 0."""
    if text == "auto":
        return text
    return nonneg_int(text)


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


# ----------------------------------------------------------------------------------------------
# run

def run(args) -> int:
    import vitrail

    parser = args.parser
    camera, light, window = size(args.camera), size(args.light), args.window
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
        if args.ensemble is not None:
            parser.error("--ensemble needs --dictionary (sparse recovery, eqs. 10-12)")
    if args.ensemble not in (None, 0, "auto") and (args.tile or args.scheduler):
        parser.error("--ensemble runs in memory: drop --tile/--scheduler (tiled recovery has no ensemble)")
    mu = _parse_mu(args.mu) if args.dictionary else None
    if not args.out.lower().endswith(".exr"):
        parser.error(f"--out {args.out}: the LTM file must end in .exr")
    if args.manifest and (args.observations or args.illuminations):
        parser.error("give either --manifest or --observations/--illuminations, not both")
    if not args.manifest and (not args.observations or not args.illuminations):
        parser.error("give --observations and --illuminations (or --manifest)")

    D = None
    if args.dictionary:
        check_exists(args.dictionary)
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
    if args.scheduler and not args.tile:
        args.tile = 256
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
# inputs

class _Inputs:
    """What recovery reads: two stacks (arrays, or file-backed sources read region by region) and
    the geometry. Built apart from the recovery call so that any input feeds either path."""

    def __init__(self, observations, illuminations, camera, light, window, mapped=None, color_space=None,
                 what="", skipped=()):
        self.observations, self.illuminations = observations, illuminations
        self.camera, self.light, self.window = camera, light, window
        self.mapped = mapped  # a BandGeometry whose camera-to-light map to keep (a manifest's), else None
        self.color_space, self.what, self.skipped = color_space, what, list(skipped)

    @property
    def frames(self) -> int:
        Y = self.observations
        return int(Y.shape[0]) if isinstance(Y, np.ndarray) else int(Y.frames)

    def geometry(self):
        import vitrail

        if self.mapped is not None:
            return self.mapped.with_window(self.window)
        return vitrail.BandGeometry(camera_size=self.camera, light_size=self.light, window=self.window)


def _read_manifest(path: str) -> dict:
    """A 'vitrail simulate' manifest.json: must name the observations and illuminations .npy files."""
    check_exists(path)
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


def _inputs_from_arrays(obs_path, ill_path, camera, light, window) -> _Inputs:
    Y = load_stack(obs_path, "observations", camera, "the camera (--camera W H)")
    L = load_stack(ill_path, "illuminations", light, "the light plane (--light W H)")
    if Y.shape[0] != L.shape[0]:
        raise CliError(f"{obs_path}, {ill_path}: {Y.shape[0]} observation(s) but {L.shape[0]} "
                       f"illumination(s); each observation needs its illumination", EXIT_USAGE)
    if L.shape[3] not in (1, Y.shape[3]):
        raise CliError(f"{ill_path}: {L.shape[3]} light channel(s) but the observations have {Y.shape[3]}; "
                       f"expected 1 (white light) or {Y.shape[3]}", EXIT_USAGE)
    camera = camera or (Y.shape[2], Y.shape[1])
    light = light or (L.shape[2], L.shape[1])
    inputs = _Inputs(Y, L, camera, light, window, what=f"{obs_path}, {ill_path}")
    inputs.files = (obs_path, ill_path)  # what Dask workers open themselves (--scheduler)
    return inputs


def _inputs_from_simulation(path, camera, light, window) -> _Inputs:
    m = _read_manifest(path)
    base = os.path.dirname(os.path.abspath(path))
    try:
        if camera is None and m.get("camera_size") is not None:
            camera = size(m["camera_size"])
        if light is None and m.get("light_size") is not None:
            light = size(m["light_size"])
        if window is None and m.get("window") is not None:
            window = int(m["window"])
    except (TypeError, ValueError, IndexError):
        raise CliError(f"{path}: camera_size/light_size must be [W, H] and window an integer") from None
    return _inputs_from_arrays(os.path.join(base, m["observations"]), os.path.join(base, m["illuminations"]),
                               camera, light, window)


def _inputs_from_capture(path, camera, light, window) -> _Inputs:
    import vitrail

    m = load_capture(path)
    try:
        g = m.geometry  # the manifest's map: affine, homography, map file or calibration result
    except ValueError as exc:
        raise CliError(f"{path}: {exc}", EXIT_USAGE) from None
    except (OSError, vitrail.Error) as exc:  # a map file that cannot be read or does not fit
        raise CliError(f"{path}: {exc}", EXIT_FAILURE) from None
    for flag, given, have, name in (("--camera", camera, g.camera_size, "camera_size"),
                                    ("--light", light, g.light_size, "light_size")):
        if given is not None and tuple(given) != tuple(have):
            raise CliError(f"{path}: geometry.{name} is {have[0]}x{have[1]} but {flag} is {given[0]}x{given[1]}; "
                           f"leave {flag} out to use the manifest's", EXIT_USAGE)
    src = _Inputs(m.observations, m.illuminations, tuple(g.camera_size), tuple(g.light_size),
                  window if window is not None else int(g.window), mapped=g, color_space=m.working_space,
                  what=path, skipped=m.skipped)
    src.manifest = m
    return src


# ----------------------------------------------------------------------------------------------
# recovery

def _parse_saturation(text: str):
    t = text.strip().lower()
    if t in ("auto", "none"):
        return None if t == "none" else "auto"
    try:
        value = float(t)
    except ValueError:
        raise CliError(f"--saturation: expected 'auto', 'none' or a positive level, got {text!r}") from None
    if not value > 0:
        raise CliError(f"--saturation: the level must be positive, got {text!r}")
    return value


def _recovery_options(args, D, mu) -> dict:
    saturation = _parse_saturation(args.saturation)
    if D is None:
        return dict(saturation=saturation)
    return dict(mu=None if mu == "unbounded" else mu, shift=1 if args.shift is None else args.shift,
                shift_mode=args.shift_mode or "auto", coupled=args.coupled,
                mu_scale=1.0 if args.mu_scale is None else args.mu_scale, saturation=saturation,
                **(dict(ensemble=args.ensemble) if args.ensemble not in (None, "auto") and not args.tile
                   and not args.scheduler else {}))


def _recover_in_memory(inputs: _Inputs, g, D, options: dict, args):
    """Reads both stacks whole (readRegion over the full image), then eq. (7) or eqs. (10)-(12)."""
    import vitrail

    Y, L = inputs.observations, inputs.illuminations
    if not isinstance(Y, np.ndarray):
        with Progress("read images", not args.quiet) as bar:
            Y, L = inputs.manifest.read_stacks(threads=args.threads, progress=bar)
        if L.shape[3] not in (1, Y.shape[3]):
            raise CliError(f"{inputs.what}: the illuminations have {L.shape[3]} channel(s) but the observations "
                           f"{Y.shape[3]}; expected 1 (white light) or {Y.shape[3]}", EXIT_USAGE)
    with Progress("recover", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if D is None:
            ltm = vitrail.recover_banded(Y, L, g, threads=args.threads, progress=bar, **options)
        else:
            opts = dict(options)
            ltm = vitrail.recover_sparse(Y, L, g, D, opts.pop("mu"), opts.pop("shift"), threads=args.threads,
                                         progress=bar, **opts)
    report_warnings("recover", caught)
    if inputs.color_space:
        ltm.set_metadata("color_space", inputs.color_space)
    save_ltm(ltm, args.out, args.compression, inputs.color_space)
    return ltm.kind, ltm.channels, ltm.geometry.window, ltm.metadata


def _recover_tiled(inputs: _Inputs, g, D, options: dict, args):
    """Tile by tile through vitrail.recover_tiled: only each tile's region of every frame is read."""
    import vitrail

    check_output_folder(args.out)
    extra = dict(options)
    if inputs.color_space:
        extra["color_space"] = inputs.color_space
    Y, L = inputs.observations, inputs.illuminations
    client = None
    if args.scheduler:
        from vitrail.distributed import NpyStackSource, connect

        try:
            client = connect(args.scheduler)
        except ValueError as exc:
            raise CliError(str(exc), EXIT_USAGE) from None
        except ConnectionError as exc:
            raise CliError(str(exc), EXIT_FAILURE) from None
        if getattr(inputs, "files", None):
            # Workers memory-map the .npy files themselves rather than receive their bytes.
            Y, L = NpyStackSource(inputs.files[0]), NpyStackSource(inputs.files[1])
        if not args.quiet:
            n = len(client.scheduler_info().get("workers", {}))
            print(f"recover: {n} Dask worker(s) at {client.scheduler.address}", file=sys.stderr)
    try:
        with Progress("recover", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = vitrail.recover_tiled(Y, L, g, args.out, method="banded" if D is None else "sparse",
                                           dictionary=D, tile=args.tile, resume=args.resume, threads=args.threads,
                                           progress=bar, compression=args.compression, client=client, **extra)
    finally:
        if client is not None:
            cluster = client.cluster if args.scheduler.startswith("local:") else None
            client.close()
            if cluster is not None:
                cluster.close()
    report_warnings("recover", caught)
    info = vitrail.inspect(args.out)
    if not args.quiet and report.get("tiles_reused"):
        print(f"resumed: {report['tiles_reused']} of {report['tiles']} tile(s) reused from the previous run")
    return info.get("kind"), info.get("channels"), info.get("window"), report.get("metadata", {})
