"""The float type of the learned front end's per-edge networks at run time.

On a CPU with native bfloat16 matrix units (AVX-512 BF16 or AMX), a 128x128 Linear over the
~5,000 edges of a window runs ~3.5x faster in bfloat16 than in float32; where bfloat16 is only
emulated it is ~10x slower (docs/speed.md). ``auto`` therefore picks bfloat16 only where the
CPU has it, and on a CUDA device only where the GPU supports it (``torch.cuda.is_bf16_supported``;
not yet measured on a GPU). Training and online learning keep float32: only the frozen, no-gradient
prediction uses the copy.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from avio.errors import ConfigError

PRECISIONS = ("auto", "fp32", "bf16")
# /proc/cpuinfo flags of native bfloat16 dot products (x86: AVX-512 BF16, AMX BF16)
_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_has_native_bf16(cpuinfo: str | None = None) -> bool:
    """Whether this CPU computes bfloat16 products natively (Linux: from /proc/cpuinfo's
    flags; elsewhere False). ``cpuinfo`` replaces the file's text (tests)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text(errors="replace")
        except OSError:
            return False
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.partition(":")[2].split())
            return any(f in flags for f in _BF16_FLAGS)
    return False


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """``fp32`` or ``bf16`` for a requested ``precision`` on ``device`` (``auto``: bf16 where
    the CPU has it natively, or on CUDA where the GPU supports it; else fp32)."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision {precision!r}; choose from {list(PRECISIONS)}")
    if precision != "auto":
        return precision
    if torch.device(device).type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_native_bf16() else "fp32"


class LowPrecisionCopy:
    """A bfloat16 copy of the module that ``source`` returns, for no-gradient inference, made
    again whenever that module is replaced or its parameters change in place (an
    online-learning step, a loaded state dict)."""

    def __init__(self, source: Callable[[], nn.Module], dtype: torch.dtype = torch.bfloat16
                 ) -> None:
        self.source, self.dtype = source, dtype
        self._copy: nn.Module | None = None
        self._stamp: tuple | None = None

    def _current_stamp(self) -> tuple:
        # every in-place write to a tensor bumps its version counter (optimizer steps do)
        return tuple((id(p), p._version) for p in self.source().parameters())

    def get(self) -> nn.Module:
        """The copy, up to date with the module's parameters."""
        stamp = self._current_stamp()
        if self._copy is None or stamp != self._stamp:
            self._copy = copy.deepcopy(self.source()).to(self.dtype).eval()
            self._copy.requires_grad_(False)
            self._stamp = stamp
        return self._copy
