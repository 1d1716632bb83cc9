"""``vitrail plan``: what a capture's illuminations resolve, before any recovery (vitrail.plan_capture)."""
from __future__ import annotations

import json

import numpy as np

from ._args import Formatter, odd_window, positive_int
from ._errors import EXIT_OK, EXIT_USAGE, CliError
from ._files import check_exists, load_capture, load_stack


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "plan", formatter_class=Formatter, help="plan a capture from its illuminations alone",
        description="From the illuminations alone: the directions of light each window resolves, the relit "
                    "SNR to expect under lights the capture never shows (floodlight, checkerboard, line), "
                    "which frames to keep, and whether a target is met or how many more days (or captures "
                    "like this one) would meet it. The expected error is that of the best linear estimate "
                    "under the dictionary's prior (without --dictionary: what the frames alone determine).\n\n"
                    "example:\n  vitrail plan --illuminations sky.npy --window 9 --dictionary glass.exr "
                    "--target 20 --frames-per-day 69")
    p.add_argument("--illuminations", metavar="L.npy", help="illuminations, float32 (P, H_l, W_l, C or 1), in time order")
    p.add_argument("--manifest", metavar="MANIFEST", help="a capture manifest instead (its illuminations are read)")
    p.add_argument("--window", type=odd_window, metavar="W",
                   help="band window width in light pixels (default: the dictionary's, the manifest's, else 9)")
    p.add_argument("--dictionary", metavar="DICT.exr", help="the material's dictionary: the prior and its floor")
    p.add_argument("--noise", type=float, default=0.01, metavar="SIGMA",
                   help="noise relative to a frame's typical observation")
    p.add_argument("--target", type=float, metavar="DB", help="relit SNR to reach")
    p.add_argument("--target-light", default="checkerboard", choices=["floodlight", "checkerboard", "line"],
                   help="the test light the target is for")
    p.add_argument("--frames-per-day", type=positive_int, metavar="N",
                   help="frames are in time order, N a day: the plan then grows by day and counts days")
    p.add_argument("--keep-out", metavar="KEEP.txt", help="write the frames to keep, one index a line")
    p.add_argument("--json", action="store_true", help="print the whole plan as JSON")
    p.set_defaults(func=run, parser=p)


def run(args) -> int:
    import vitrail

    if bool(args.illuminations) == bool(args.manifest):
        args.parser.error("give --illuminations or --manifest (one of them)")
    D = None
    if args.dictionary:
        check_exists(args.dictionary)
        D = vitrail.load_dictionary_exr(args.dictionary)
    window = args.window
    if args.manifest:
        m = load_capture(args.manifest)
        _, L = m.read_stacks()
        window = window or int(m.geometry.window)
    else:
        L = load_stack(args.illuminations, "illuminations", None, "")
    if D is not None:
        if window is not None and window != int(D.window):
            raise CliError(f"{args.dictionary}: atoms are {D.window}x{D.window} but the window is {window}", EXIT_USAGE)
        window = int(D.window)
    window = window or 9
    P, H, W = (int(v) for v in L.shape[:3])
    g = vitrail.BandGeometry(camera_size=(W, H), light_size=(W, H), window=window)
    days = None
    if args.frames_per_day:
        days = np.arange(P) // args.frames_per_day
    plan = vitrail.plan_capture(L, g, D, noise=args.noise, target_db=args.target, target_light=args.target_light,
                                frame_days=days)
    if args.keep_out:
        with open(args.keep_out, "w") as f:
            f.writelines(f"{p}\n" for p in sorted(plan.keep))
    if args.json:
        print(json.dumps(plan.as_dict(), indent=2, default=_plain))
    else:
        print(plan.format())
    return EXIT_OK


def _plain(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
