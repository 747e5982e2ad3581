"""Where the torch work runs: ``--device cpu|cuda``, checked once, and the helpers that move a
dataclass of tensors there and say where a module lives.

The rule (docs/speed.md, "GPU path"): every component takes CPU tensors and numpy arrays at its
interface and moves them to its device inside (the learned front end, the torch window solver,
the bias GRU, the learner, pre-training); GTSAM and the tracker's own state stay on the CPU.
On the CPU every move is a no-op (``Tensor.to`` returns the tensor itself), so the CPU path
computes exactly what it computed before devices existed.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

import torch
from torch import nn

from avio.errors import ConfigError

DEVICES = ("cpu", "cuda")
T = TypeVar("T")


def resolve_device(name: str | torch.device) -> torch.device:
    """The torch device of ``--device name``: a ConfigError (one line at the command line) for
    an unknown name, or for cuda where torch sees no CUDA device."""
    kind = name.type if isinstance(name, torch.device) else str(name).split(":")[0]
    if kind not in DEVICES:
        raise ConfigError(f"unknown device {str(name)!r}; choose from {list(DEVICES)}")
    if kind == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: torch {torch.__version__} sees no CUDA device "
                          f"(a CPU build of torch, or no GPU); use --device cpu")
    return torch.device(name)


def is_cpu(device: str | torch.device) -> bool:
    """Whether ``device`` is the CPU (the C++ correlation, ONNX Runtime and GTSAM run there)."""
    return torch.device(device).type == "cpu"


def module_device(module: nn.Module | None) -> torch.device:
    """The device of ``module``'s first parameter or buffer (the CPU without one, or for None):
    where the tensors it is trained on belong."""
    if module is not None:
        for t in (*module.parameters(), *module.buffers()):
            return t.device
    return torch.device("cpu")


def to_device(obj: T, device: str | torch.device) -> T:
    """The dataclass ``obj`` with its tensor fields on ``device`` (``obj`` itself when they are
    already there, so nothing is copied on the CPU path)."""
    dev = torch.device(device)
    moved = {f.name: v.to(dev) for f in dataclasses.fields(obj)
             if isinstance(v := getattr(obj, f.name), torch.Tensor) and v.device != dev}
    return dataclasses.replace(obj, **moved) if moved else obj
