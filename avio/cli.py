"""Shared plumbing of the command-line scripts."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from avio.errors import AvioError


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
