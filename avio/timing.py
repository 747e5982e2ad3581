"""Repeated wall and CPU timing of a call: the one sampling loop benchmarks and profilers share."""

from __future__ import annotations

import time
from collections.abc import Callable

from avio.errors import ConfigError


def sample_times(fn: Callable[[], object], repeats: int, warmup: int = 1
                 ) -> tuple[list[float], list[float]]:
    """Wall and process-CPU milliseconds of ``repeats`` calls of ``fn`` after ``warmup`` calls."""
    if repeats < 1:
        raise ConfigError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return wall, cpu
