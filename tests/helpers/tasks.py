"""Tasks for the scheduler tests, in a module of their own: a spawned child process imports
it to run one, so it stays light (no torch)."""

from __future__ import annotations

import os

from avio.errors import DataError


def scheduler_task(kind: str) -> int:
    """``pid``: this process's id; ``raise``: an avio error (not picklable as itself);
    ``die``: the process ends at once, as a crash would."""
    if kind == "raise":
        raise DataError("some/file.csv", "bad row")
    if kind == "die":
        os._exit(3)
    return os.getpid()
