"""CPU threads of the process: torch's pool for the networks, one thread for the BLAS under numpy
(and, set at the same time, an allocator that keeps freed memory: ``avio.allocator``).

The back end's numpy algebra works on small matrices (a window's Schur blocks), where a second
OpenBLAS thread buys nothing; worse, OpenBLAS threads spin after each call and took a core from
torch: on 2 cores the encoder ran at 131 ms a frame beside the GTSAM window instead of 74 ms.
"""

from __future__ import annotations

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
