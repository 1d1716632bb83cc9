"""The ``vitrail`` command line: a thin layer over the :mod:`vitrail` module.

Subcommands::

    vitrail simulate --out DIR            simulated acquisition: truth.exr, patterns.npy, observations.npy
    vitrail calibrate --manifest capture.toml   the camera-to-light map from structured-light frames
    vitrail plan --illuminations L.npy [--dictionary D.exr] [--target DB]   what a capture resolves
    vitrail learn LTM.exr ... --out D.exr  a material dictionary (Algorithm 1)
    vitrail recover ... --out ltm.exr     eq. (7), or eqs. (10)-(12) with --dictionary
    vitrail recover --manifest capture.toml -o ltm.exr [--tile N]   from a folder of images
    vitrail relight LTM.exr --light l.exr --out out.exr [--color-space ACEScg] [--preview p.png]
    vitrail info FILE [--json]            the headers of an LTM, dictionary or image file
    vitrail manifest init FOLDER --observations 'obs_*.exr' --illuminations 'light_*.exr'
    vitrail manifest check capture.toml   every problem of a capture manifest and its files

Exit codes: 0 success, 1 runtime failure (vitrail.Error, OSError), 2 bad usage or arguments
(including a ValueError from the library), 130 cancelled (Ctrl-C). Errors are written to stderr
as ``vitrail <command>: error: <message>``.

Each command is one module (simulate, calibrate, plan, learn, recover, relight, info, manifest) with
``add_parser(subparsers)``, which registers it with ``set_defaults(func=run, parser=...)``, and
``run(args)``; main() only parses and dispatches to ``args.func``.
"""
from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from . import calibrate, info, learn, manifest, plan, recover, relight, simulate
from ._args import Formatter
from ._errors import EXIT_CANCELLED, EXIT_FAILURE, EXIT_USAGE, CliError

__all__ = ["build_parser", "main"]

_COMMANDS = (simulate, calibrate, plan, learn, recover, relight, info, manifest)  # in the order --help lists them


def build_parser() -> argparse.ArgumentParser:
    try:
        from .. import __version__ as version
    except Exception:  # pragma: no cover - native module missing
        version = "unknown"
    parser = argparse.ArgumentParser(
        prog="vitrail", formatter_class=Formatter,
        description="Recover light transport matrices (LTMs) of stained glass and relight them.\n\n"
                    "Sizes are given as W H (width then height) in pixels; arrays are float32 .npy with\n"
                    "observations (P, H_c, W_c, C), illuminations (P, H_l, W_l, C or 1), images (H, W, C).",
        epilog="exit codes: 0 success, 1 runtime failure, 2 bad usage or input, 130 cancelled (Ctrl-C).\n"
               "Run 'vitrail COMMAND --help' for each command's options.")
    parser.add_argument("--version", action="version", version=f"vitrail {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in _COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Runs the command line; returns the exit code (never calls sys.exit)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error (argparse printed it)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    cmd = args.command
    try:
        import vitrail
    except ImportError as exc:
        print(f"vitrail {cmd}: error: cannot import the vitrail module: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    try:
        return args.func(args)
    except SystemExit as exc:  # args.parser.error() inside a command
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
