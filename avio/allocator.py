"""Keep freed heap memory mapped, so that the per-frame tensors do not page-fault every frame.

A frame's networks allocate and free hundreds of 1-3 MB tensors. glibc's defaults return such
blocks to the kernel (``mmap``/``munmap``, heap trimming) and every new one is page-faulted in
again: on MH_01 that was ~13 s of system time in a 75 s run, and the correspondence predictor's
message passing ran at 21-29 ms a call instead of ~15 ms (``docs/speed.md``). Holding up to a
few hundred MB of freed heap costs nothing else; other C libraries are left alone.
"""

from __future__ import annotations

import ctypes
import sys

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 32 << 20  # blocks below this come from the heap (glibc's upper limit)
TRIM_THRESHOLD = 256 << 20  # free heap kept at the top before it is given back
TOP_PAD = 64 << 20  # extra heap taken (and kept) whenever it grows


def keep_freed_memory() -> bool:
    """Set glibc's allocator to keep freed blocks for reuse; False where it is not glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:  # the symbols already loaded into the process (no ldconfig subprocess to find libc)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # musl and others have no mallopt
        return False
    ok = [mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD), mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD),
          mallopt(_M_TOP_PAD, TOP_PAD)]
    return all(v == 1 for v in ok)
