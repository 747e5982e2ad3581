"""Viewers of a running tracker: listeners that read it, never parts of its loop.

``open_rerun`` builds the rerun one (``avio.viewer.rerun_log``; the optional extra
``avio[viewer]``): nothing of rerun is imported until it is called.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from avio.data.types import PinholeCamera
from avio.errors import ConfigError

if TYPE_CHECKING:
    from avio.viewer.rerun_log import RerunViewer
    from avio.vio.keyframe_map import MapCollector

DISPLAY_VARS = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")


def check_display(environ: dict[str, str] | None = None, platform: str = sys.platform) -> None:
    """ConfigError on a Linux machine without a display: rerun's spawned viewer would die
    there while the recording waits on it (macOS and Windows always have one)."""
    environ = os.environ if environ is None else environ
    if platform.startswith("linux") and not any(environ.get(v) for v in DISPLAY_VARS):
        raise ConfigError("--viewer needs a display (DISPLAY and WAYLAND_DISPLAY are unset); "
                          "record with --rerun-save FILE.rrd and open it with 'rerun FILE.rrd' "
                          "where there is one")


def open_rerun(camera: PinholeCamera, T_bc: np.ndarray, image_of: Callable[[int], np.ndarray],
               collector: MapCollector | None = None, spawn: bool = False,
               save: str | Path | None = None, **options: object) -> RerunViewer:
    """A :class:`RerunViewer` that logs to a spawned viewer (``spawn``) and/or the file
    ``save`` (.rrd); ConfigError without rerun-sdk or, for ``spawn``, without a display."""
    if spawn:
        check_display()
    try:  # the optional extra avio[viewer]: imported only when a viewer is asked for
        from avio.viewer.rerun_log import RerunViewer, recording
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] != "rerun":
            raise
        raise ConfigError("--viewer and --rerun-save need rerun-sdk: pip install "
                          "'avio[viewer]' (or rerun-sdk)") from None
    return RerunViewer(recording(spawn, save), camera, T_bc, image_of, collector, **options)
