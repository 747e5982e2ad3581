"""A small network on disk: its weights as safetensors at ``path`` and a JSON description at
``path`` + ``.json``, both written atomically; reading either gives a ``WeightsError`` that names
the file and the problem (the bias GRU and the learned refiner are stored this way)."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from avio.errors import WeightsError
from avio.io_utils import atomic_write_with


def meta_path(path: Path) -> Path:
    """Where the description of the weights at ``path`` lives."""
    return path.with_name(path.name + ".json")


def save_module(path: str | Path, module: nn.Module, meta: dict) -> None:
    """``module``'s weights to ``path`` and ``meta`` beside it, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    atomic_write_with(path, lambda tmp: save_file(tensors, tmp))
    text = json.dumps(meta, indent=2)
    atomic_write_with(meta_path(path), lambda tmp: Path(tmp).write_text(text))


def read_meta(path: str | Path, fmt: str) -> dict:
    """The description of the weights at ``path``, after checking both files exist and that it
    is JSON of format ``fmt``."""
    path = Path(path)
    for p in (path, meta_path(path)):
        if not p.is_file():
            raise WeightsError(p, "file not found")
    try:
        meta = json.loads(meta_path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise WeightsError(meta_path(path), f"not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise WeightsError(meta_path(path), f"expected format {fmt!r}")
    return meta


def load_weights(path: str | Path, module: nn.Module) -> None:
    """The safetensors at ``path`` into ``module``: the same tensor names and shapes, or a
    ``WeightsError`` saying which differ."""
    path = Path(path)
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise WeightsError(path, f"not a safetensors file ({exc})") from None
    expected = module.state_dict()
    if set(tensors) != set(expected):
        raise WeightsError(path, f"tensor names differ from the network's: "
                                 f"missing {sorted(set(expected) - set(tensors))}, "
                                 f"unexpected {sorted(set(tensors) - set(expected))}")
    for k, v in tensors.items():
        if v.shape != expected[k].shape:
            raise WeightsError(path, f"{k}: shape {tuple(v.shape)}, network expects "
                                     f"{tuple(expected[k].shape)}")
    module.load_state_dict(tensors)
