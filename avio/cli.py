"""Shared plumbing of the command-line scripts."""

from __future__ import annotations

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
