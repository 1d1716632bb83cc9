"""``vitrail manifest init|check``: write a capture manifest for a folder of images, or check one
and every file it names."""
from __future__ import annotations

import os

import numpy as np

from ._args import Formatter, RenamedFlag, odd_window, positive_int
from ._errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, CliError
from ._files import load_capture, manifest_problems


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "manifest", formatter_class=Formatter, help="write or check a capture manifest",
        description="Capture manifests list the image files of an acquisition (docs/capture_manifest.md)."
                    "\n\n  vitrail manifest init FOLDER --observations 'obs_*.exr' --illuminations "
                    "'light_*.exr'\n  vitrail manifest check FOLDER/capture.toml")
    actions = p.add_subparsers(dest="manifest_command", metavar="ACTION", required=True)
    _add_init(actions)
    _add_check(actions)


def _add_init(actions) -> None:
    q = actions.add_parser(
        "init", formatter_class=Formatter, help="write a manifest for a folder of images",
        description="Write a capture manifest for the images of FOLDER named by glob patterns, paired "
                    "in natural order (obs_2 before obs_10). Sizes come from the first files; colour "
                    "spaces default to the OCIO file rules (EXR/HDR scene-linear, PNG/JPEG sRGB). "
                    "Every file's header is checked before anything is written.")
    q.add_argument("folder", metavar="FOLDER", help="folder holding the images (patterns are relative to it)")
    q.add_argument("--observations", default="obs_*", metavar="GLOB",
                   help="pattern of the observation images ('/' matches folders, e.g. 'obs/*.exr')")
    q.add_argument("--illuminations", default="light_*", metavar="GLOB", help="pattern of the illumination images")
    q.add_argument("-o", "--out", metavar="MANIFEST", help="manifest to write, .toml or .json (default: FOLDER/capture.toml)")
    q.add_argument("--window", type=odd_window, default=9, metavar="W", help="band window width in light pixels (odd)")
    q.add_argument("--working-space", metavar="NAME",
                   help="OCIO colour space the frames are converted into (default: the config's scene_linear, "
                        "'Linear Rec.709')")
    q.add_argument("--observation-color-space", "--observation-colorspace", action=RenamedFlag,
                   dest="observation_color_space", metavar="NAME",
                   help="colour space of every observation file (default: the OCIO file rules; "
                        "--observation-colorspace is the old spelling)")
    q.add_argument("--illumination-color-space", "--illumination-colorspace", action=RenamedFlag,
                   dest="illumination_color_space", metavar="NAME",
                   help="colour space of every illumination file (default: the OCIO file rules; "
                        "--illumination-colorspace is the old spelling)")
    q.add_argument("--bracket", type=positive_int, metavar="N",
                   help="every N consecutive observation files are one exposure bracket (merged into one HDR frame)")
    q.add_argument("--ev", metavar="EV,EV,...",
                   help="with --bracket, the exposure of each file of a bracket in stops, e.g. '-4,-2,0,2,4' "
                        "(default: each file's EXIF ExposureTime)")
    q.add_argument("--force", action="store_true", help="replace an existing manifest")
    q.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    q.set_defaults(func=run_init, parser=q)


def _add_check(actions) -> None:
    q = actions.add_parser(
        "check", formatter_class=Formatter, help="check a manifest and every file it names",
        description="Read a capture manifest and every file's header; list every problem (missing "
                    "files, sizes, channels, exposures, colour spaces), each naming the file. Exit 0 if "
                    "the manifest is usable, 1 otherwise.")
    q.add_argument("manifest", metavar="MANIFEST", help="capture manifest (.toml or .json)")
    q.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    q.set_defaults(func=run_check, parser=q)


def run_init(args) -> int:
    import vitrail

    parser = args.parser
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
                              working_space=args.working_space, observation_color_space=args.observation_color_space,
                              illumination_color_space=args.illumination_color_space, window=args.window,
                              bracket=args.bracket or 0, ev=ev)
    problems = m.check()
    if problems:
        raise CliError(manifest_problems("invalid capture manifest:\n" + "\n".join(problems)), EXIT_FAILURE)
    m.save(out)
    if not args.quiet:
        g = m.geometry
        print(f"wrote {out}: {m.frames} pair(s), camera {g.camera_size[0]}x{g.camera_size[1]}, light "
              f"{g.light_size[0]}x{g.light_size[1]}, window {g.window}, working space {m.working_space}")
    return EXIT_OK


def run_check(args) -> int:
    m = load_capture(args.manifest, check=False)
    problems = m.check()
    if problems:
        raise CliError(manifest_problems("invalid capture manifest:\n" + "\n".join(problems)), EXIT_FAILURE)
    if not args.quiet:
        gd = m.geometry_dict
        cal = m.calibration
        obs, ill = m.observations, m.illuminations
        brackets = sum(1 for p in m.pairs if not p["skip"] and p["observation"]["bracket"])
        print(f"{args.manifest}: ok")
        print(f"  pairs          {m.frames} used of {len(m.pairs)}" + (f", {brackets} bracketed" if brackets else ""))
        print(f"  camera         {gd['camera_size'][0]}x{gd['camera_size'][1]}, {obs.channels} channel(s)")
        print(f"  light          {gd['light_size'][0]}x{gd['light_size'][1]}, {ill.channels} channel(s)")
        print(f"  window         {gd['window']}")
        if cal is not None:
            state = "pending: run 'vitrail calibrate --manifest " + args.manifest + "'" if cal["pending"] else "done"
            print(f"  calibration    {len(cal['frames'])} frame(s) -> {cal['output']} ({state})")
        if gd.get("pending_calibration") is None:
            g = m.geometry
            what = {"scaling": "scaling (fronto-parallel)", "affine": f"affine {list(g.affine or ())}",
                    "homography": "homography " + str(np.round(g.homography, 6).tolist()),
                    "dense": f"map {gd.get('map', '')}"}[g.map_kind]
            blind = f", {g.blind_pixels} pixel(s) see no light plane" if g.blind_pixels else ""
            print(f"  map            {what}{blind}")
        print(f"  working space  {m.working_space}")
        for i, reason in m.skipped:
            print(f"  skipped        pairs[{i}]: {reason}")
    return EXIT_OK
