"""CPU threads of the process: torch's pool for the networks, one thread for the BLAS under numpy
(and, set at the same time, an allocator that keeps freed memory: ``avio.allocator``).

The back end's numpy algebra works on small matrices (a window's Schur blocks), where a second
OpenBLAS thread buys nothing; worse, OpenBLAS threads spin after each call and took a core from
torch: on 2 cores the encoder ran at 131 ms a frame beside the GTSAM window instead of 74 ms.
"""

from __future__ import annotations

import os
import time

import torch
from threadpoolctl import threadpool_limits

from avio.allocator import keep_freed_memory
from avio.errors import ConfigError


def set_threads(torch_threads: int) -> None:
    """Use ``torch_threads`` threads for torch and one for numpy's BLAS, for the whole process,
    and keep freed heap memory mapped (every command that tracks or trains calls this first)."""
    if torch_threads < 1:
        raise ConfigError(f"threads must be >= 1, got {torch_threads}")
    torch.set_num_threads(int(torch_threads))
    threadpool_limits(limits=1, user_api="blas")
    keep_freed_memory()


def _cpu_jiffies() -> tuple[float, float]:
    """(busy, own): jiffies all CPUs spent busy since boot (``/proc/stat``), and this
    process's user + system jiffies (``/proc/self/stat``). Linux only."""
    with open("/proc/stat") as f:
        vals = [float(x) for x in f.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)  # idle + iowait
    with open("/proc/self/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return sum(vals) - idle, float(fields[11]) + float(fields[12])  # utime, stime


class ThreadGovernor:
    """Follows the cores other processes leave free: every ``every`` calls, torch's thread count
    becomes the free cores (all cores less the other processes' load since the last check),
    between 1 and ``max_threads``. Two threads on two cores beside a busy process ran MH_01 at
    13 frames/s, one thread at 26 (docs/speed.md, tenth round). Inert where ``/proc`` is not."""

    def __init__(self, max_threads: int, every: int = 20, first: int = 5) -> None:
        self.max_threads, self.every, self.first = int(max_threads), int(every), int(first)
        self.cores = os.cpu_count() or 1
        self.changes: list[tuple[int, int]] = []  # (call, threads) where the count changed
        self._calls = 0
        try:
            self._last: tuple[float, float, float] | None = (time.monotonic(), *_cpu_jiffies())
        except (OSError, ValueError, IndexError):
            self._last = None

    def __call__(self, *_: object) -> None:
        """One step (a tracked frame); re-decides the thread count after ``first`` steps (a
        process already busy beside the start costs 20 frames at half speed otherwise), then
        every ``every`` steps."""
        self._calls += 1
        if self._last is None or (self._calls % self.every and self._calls != self.first):
            return
        t0, busy0, own0 = self._last
        now, busy, own = time.monotonic(), *_cpu_jiffies()
        self._last = (now, busy, own)
        ticks = os.sysconf("SC_CLK_TCK") * max(now - t0, 1e-3)
        others = max(0.0, (busy - busy0) - (own - own0)) / ticks  # cores kept busy by others
        want = max(1, min(self.max_threads, int(self.cores - others + 0.5)))
        if want != torch.get_num_threads():
            torch.set_num_threads(want)
            self.changes.append((self._calls, want))
