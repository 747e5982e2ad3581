"""Process threads: torch's pool as asked, numpy's BLAS held to one thread; the allocator keeps
freed memory."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from threadpoolctl import threadpool_info

import avio.threads as threads_mod
from avio.errors import ConfigError
from avio.threads import ThreadGovernor, set_threads


def test_set_threads_sets_torch_and_holds_blas_to_one() -> None:
    before = torch.get_num_threads()
    try:
        set_threads(2)
        assert torch.get_num_threads() == 2
        blas = [p for p in threadpool_info() if p["user_api"] == "blas"]
        assert blas and all(p["num_threads"] == 1 for p in blas)
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ConfigError, match="threads must be >= 1"):
        set_threads(0)


def test_governor_follows_the_cores_other_processes_leave(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """Simulated clock and CPU counters: another process takes one of two cores, then leaves."""
    clock = {"t": 0.0, "busy": 0.0, "own": 0.0}
    monkeypatch.setattr(threads_mod.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(threads_mod, "_cpu_jiffies", lambda: (clock["busy"], clock["own"]))
    monkeypatch.setattr(threads_mod.os, "cpu_count", lambda: 2)
    tick = threads_mod.os.sysconf("SC_CLK_TCK")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        gov = ThreadGovernor(max_threads=2, every=3, first=0)

        def second(own_cores: float, other_cores: float) -> None:  # one second of use
            clock["t"] += 1.0
            clock["own"] += own_cores * tick
            clock["busy"] += (own_cores + other_cores) * tick

        for other, want in ((0.0, 2), (1.0, 1), (1.0, 1), (0.1, 2)):
            second(1.8 if want == 2 else 1.0, other)
            for _ in range(3):
                gov()
            assert torch.get_num_threads() == want, (other, gov.changes)
        assert gov.changes == [(6, 1), (12, 2)]  # only when the count changed
        early = ThreadGovernor(max_threads=2, every=20, first=2)  # a busy start: call 2 decides
        second(1.0, 1.0)
        early()
        assert torch.get_num_threads() == 2
        early()
        assert torch.get_num_threads() == 1 and early.changes == [(2, 1)]
        solo = ThreadGovernor(max_threads=1, every=1)
        second(1.0, 0.0)
        solo()
        assert torch.get_num_threads() == 1  # never above max_threads
    finally:
        torch.set_num_threads(before)


_FAULTS = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from avio.allocator import keep_freed_memory
    assert keep_freed_memory()
def frame():  # like a frame of the networks: 30 tensors of 1-3 MB alive at once, then freed
    return [np.ones((1 << 18) * (1 + i % 3), dtype=np.float32) for i in range(30)]
for _ in range(5):  # warm up: the heap grows to its working size
    frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    frame()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc allocator only")
def test_keep_freed_memory_stops_page_faults_of_repeated_tensors() -> None:
    """Frames of 1-3 MB tensors freed and taken again: with glibc's defaults the heap is trimmed
    after each and its pages fault in again (~300,000 faults over 20 frames here); with freed memory
    kept, the pages stay mapped."""
    def faults(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True,
                             text=True, check=True)
        return int(out.stdout.strip())

    default, kept = faults("default"), faults("keep")
    assert default > 10_000, default
    assert kept < 500, kept
