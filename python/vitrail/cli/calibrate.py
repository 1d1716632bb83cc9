"""``vitrail calibrate``: the camera-to-light map of a capture, from photographs of structured-light
frames shown on the light plane (vitrail.calibration_patterns), or the frames to show.

In order: the options (add_parser), writing the patterns (_write_patterns), measuring the map
(run), and where the photographs come from (_observed_from_*)."""
from __future__ import annotations

import os
import sys
import warnings

import numpy as np

from ._args import Formatter, add_common, odd_window, positive_int, size
from ._errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, CliError
from ._files import load_capture, load_stack
from ._progress import Progress, report_warnings


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", formatter_class=Formatter, help="measure the camera-to-light map of a capture",
        description="Measure where each camera pixel sees the light plane, from photographs of the frames of "
                    "vitrail.calibration_patterns (white, black, Gray code with inverses, phase shifts) shown "
                    "on the light plane: each pixel's position is decoded through the glass's blur and colour "
                    "with a confidence, then smoothed by a fitted homography (plus lens distortion where the "
                    "data call for it).\n\nWrites OUT/calibration.json (model, homography, residuals), "
                    "OUT/map.exr (u, v, confidence, residual per camera pixel) and OUT/map.png (a picture "
                    "of the map and its confidence). A capture manifest whose [calibration] table names the "
                    "frames gets its geometry from OUT from then on: 'vitrail recover --manifest' uses it.\n\n"
                    "examples:\n"
                    "  vitrail calibrate --write-patterns frames/ --light 1920 1080   # the frames to show\n"
                    "  vitrail calibrate --manifest shots/capture.toml                 # -> shots/calibration/\n"
                    "  vitrail calibrate --observations cal.npy --light 64 48 -o cal/")
    src = p.add_argument_group("input")
    src.add_argument("--manifest", metavar="MANIFEST",
                     help="a capture manifest whose [calibration] table names the photographed frames "
                          "(docs/capture_manifest.md)")
    src.add_argument("--observations", metavar="CAL.npy",
                     help="the photographs instead, float32 (Q, H_c, W_c, C), scene-linear, in frame order")
    src.add_argument("--light", nargs=2, type=positive_int, metavar=("W", "H"),
                     help="light-plane size in pixels (default: the manifest's)")
    src.add_argument("--period", type=positive_int, metavar="N",
                     help="the patterns' period in light pixels, as shown (default: the manifest's, else "
                          "calibration_patterns' default)")
    p.add_argument("-o", "--out", metavar="DIR",
                   help="folder for calibration.json, map.exr and map.png (default: the manifest's "
                        "calibration output, 'calibration' beside it)")
    p.add_argument("--write-patterns", metavar="DIR",
                   help="write the frames to show on the light plane as 16-bit sRGB PNGs cal_000_white.png, "
                        "... (with --light, --period) and stop; a display that follows sRGB then emits the "
                        "linear patterns")
    fit = p.add_argument_group("fit")
    fit.add_argument("--window", type=odd_window, metavar="W",
                     help="band window recorded with the map (default: the manifest's)")
    fit.add_argument("--model", choices=["auto", "homography", "distortion", "measured"], default="auto",
                     help="auto: homography, plus distortion only where it fits clearly better; measured: the "
                          "decoded positions themselves")
    fit.add_argument("--min-contrast", type=float, default=0.02, metavar="F",
                     help="pixels whose white - black is below F of its robust maximum see no light")
    fit.add_argument("--saturation", type=float, metavar="LEVEL",
                     help="the camera's clipping level (default: detected; 'inf' disables)")
    add_common(p, threads=False)
    p.set_defaults(func=run, parser=p)


def _write_patterns(args) -> int:
    import vitrail

    if args.light is None:
        args.parser.error("--write-patterns needs --light W H (the light plane's size in pixels)")
    light = size(args.light)
    frames = vitrail.calibration_patterns(light, period=args.period)
    names = vitrail.calibration_frame_names(light, period=args.period)
    os.makedirs(args.write_patterns, exist_ok=True)
    for q, (frame, name) in enumerate(zip(frames, names)):
        path = os.path.join(args.write_patterns, f"cal_{q:03d}_{name}.png")
        # The patterns are linear light; a display decodes sRGB, so the file holds them encoded
        # (the phase frames' sinusoids would otherwise leave the screen bent by its gamma).
        rgb = vitrail.convert_color_space(np.repeat(frame, 3, axis=2), "Linear Rec.709", "sRGB")
        vitrail.write_image(path, np.clip(rgb, 0, 1), pixel_type="uint16", color_space="sRGB")
    if not args.quiet:
        print(f"wrote {len(frames)} frames to {args.write_patterns} ({light[0]}x{light[1]}): show them in order "
              f"on the light plane, photograph each, and list the photographs in the manifest's [calibration] "
              f"frames (or pass them to --observations)")
    return EXIT_OK


def run(args) -> int:
    if args.write_patterns:
        if args.manifest or args.observations:
            args.parser.error("--write-patterns writes the frames to show; give no --manifest or --observations")
        return _write_patterns(args)
    if bool(args.manifest) == bool(args.observations):
        args.parser.error("give --manifest (a capture manifest with a [calibration] table) or --observations")
    import vitrail

    if args.manifest:
        observed, light, period, window, out, manifest = _observed_from_manifest(args)
    else:
        if args.light is None:
            args.parser.error("--observations needs --light W H (the light plane's size in pixels)")
        if not args.out:
            args.parser.error("--observations needs --out DIR")
        observed = load_stack(args.observations, "calibration photographs", None, "")
        light, period, window, out, manifest = size(args.light), args.period, args.window, args.out, None
    patterns = vitrail.calibration_patterns(light, period=period)
    frames = observed.frames if hasattr(observed, "frames") else len(observed)
    if frames != len(patterns):
        names = vitrail.calibration_frame_names(light, period=period)
        raise CliError(f"{args.manifest or args.observations}: {frames} calibration frame(s), but the "
                       f"patterns for a {light[0]}x{light[1]} light plane (period {period or 'default'}) are "
                       f"{len(patterns)}: {', '.join(names)}", EXIT_USAGE)
    saturation = args.saturation
    with Progress("calibrate", not args.quiet) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = vitrail.calibrate(observed, patterns, window=window, min_contrast=args.min_contrast,
                                saturation=saturation, model=args.model, progress=bar)
    report_warnings("calibrate", caught)
    try:
        paths = cal.save_report(out)
    except OSError as exc:
        raise CliError(f"{out}: cannot write the calibration: {exc}", EXIT_FAILURE) from None
    if not args.quiet:
        r = cal.report()
        fmt = lambda v: "n/a" if v is None else f"{v:.3g}"  # noqa: E731
        print(f"wrote {paths['json']}, {paths['exr']}, {paths['png']}")
        print(f"  model          {r['model']}")
        print(f"  residual       rms {fmt(r['rms'])}, median {fmt(r['median_residual'])}, "
              f"95th percentile {fmt(r['p95_residual'])} light pixels")
        print(f"  decoded        {r['decoded_share']:.1%} of camera pixels; flagged {r['flagged_share']:.1%} "
              f"(no light plane)")
        if manifest is not None:
            print(f"  {args.manifest}: 'vitrail recover --manifest {args.manifest}' now uses this map")
    return EXIT_OK


def _observed_from_manifest(args):
    import vitrail

    m = load_capture(args.manifest)
    cal = m.calibration
    if cal is None:
        raise CliError(f"{args.manifest}: no [calibration] table: list the photographed calibration frames "
                       f"there (frames = [...] or a glob, in vitrail.calibration_frame_names order)", EXIT_USAGE)
    gd = m.geometry_dict
    light = tuple(gd["light_size"])
    if args.light is not None and size(args.light) != light:
        raise CliError(f"{args.manifest}: geometry.light_size is {light[0]}x{light[1]} but --light is "
                       f"{args.light[0]}x{args.light[1]}", EXIT_USAGE)
    period = args.period or cal["period"]
    window = args.window or int(gd["window"])
    out = args.out or cal["output"]
    if args.out and os.path.abspath(args.out) != os.path.abspath(cal["output"]):
        print(f"vitrail calibrate: note: {args.manifest} reads its calibration from {cal['output']}, "
              f"not {args.out}", file=sys.stderr)
    try:
        source = m.calibration_frames()
    except (vitrail.Error, OSError) as exc:
        raise CliError(f"{args.manifest}: {exc}", EXIT_FAILURE) from None
    return source, light, period, window, out, m  # calibrate reads it row block by row block

