"""Shared plumbing of the command-line scripts."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from avio.errors import AvioError

if TYPE_CHECKING:  # the scripts' --help stays free of the torch import
    from avio.vio.visual_odometry import VoConfig


def run_main(main: Callable[[], int]) -> int:
    """``main()``, with avio's input errors printed as one line and exit code 2 (no traceback)."""
    try:
        return main()
    except AvioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def add_learned_frontend_args(parser: argparse.ArgumentParser, iterations_help: str) -> None:
    """``--weights``, ``--iterations`` and ``--input-size`` of the learned front end, the same in
    every script that runs it."""
    parser.add_argument("--weights", default=None,
                        help="learned: front-end safetensors (default: the shipped ones)")
    parser.add_argument("--iterations", type=int, default=1, help=iterations_help)
    parser.add_argument("--input-size", type=int, nargs=2, default=None, metavar=("W", "H"),
                        help="learned: largest image the network sees (default: the weights'; "
                             "larger frames are shrunk, smaller ones used as they are)")


def add_tracking_args(parser: argparse.ArgumentParser) -> None:
    """``--patches``, ``--updates`` and ``--confidence-power`` of the odometry loop, the same in
    every script that tracks (defaults from :class:`VoConfig`)."""
    from avio.vio.visual_odometry import VoConfig

    parser.add_argument("--patches", type=int, default=VoConfig.patches_per_frame,
                        help="patches per frame (default %(default)s)")
    parser.add_argument("--updates", type=int, default=VoConfig.updates,
                        help="front end + solver rounds per frame (default %(default)s)")
    parser.add_argument("--confidence-power", type=float, default=None,
                        help="solver weight = front-end confidence ** this (default: the front "
                             "end's own, learned 3, KLT 1)")


def tracking_config(args: argparse.Namespace, **fields: object) -> VoConfig:
    """The :class:`VoConfig` of :func:`add_tracking_args`' options plus ``fields``."""
    from avio.vio.visual_odometry import VoConfig

    return VoConfig(patches_per_frame=args.patches, updates=args.updates,
                    confidence_power=args.confidence_power, **fields)
