"""Process threads: torch's pool as asked, numpy's BLAS held to one thread; the allocator keeps
freed memory."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from threadpoolctl import threadpool_info

from avio.errors import ConfigError
from avio.threads import set_threads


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
