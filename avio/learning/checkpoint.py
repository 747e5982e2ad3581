"""Atomic training checkpoints and the shipped safetensors weights of the front end.

Checkpoints (``torch.save`` of model, optimiser, scheduler, step) are written to a temporary
file in the target folder and moved into place with ``os.replace``, so a crash never leaves a
half-written file. The shipped weights are a safetensors file whose metadata carries the
network config and training facts, plus a readable ``.json`` copy of that metadata beside it.
The metadata is plain JSON (a training config is the JSON of its dataclass, never a ``repr``)
and holds no machine's absolute paths: paths inside the repository are written relative to it,
others as their last component (``avio.config_io.portable_path``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from avio.config_io import config_to_dict
from avio.errors import ConfigError, WeightsError
from avio.io_utils import atomic_write_with
from avio.learning.frontend_net import FrontendConfig, FrontendNet

FORMAT = "avio-frontend-v1"


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write a resumable training state atomically."""
    atomic_write_with(Path(path), lambda tmp: torch.save(state, tmp))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a training state written by :func:`save_checkpoint` (WeightsError if unusable)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(path, "checkpoint not found")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds on corrupt files
        raise WeightsError(path, f"unreadable checkpoint: {exc}") from exc


def export_weights(net: FrontendNet, path: str | Path, info: dict[str, Any]) -> None:
    """Write ``net``'s weights as safetensors plus ``<path>.json`` metadata (config + ``info``).

    ``info`` may hold dataclasses (a training config) and paths: both are written as JSON, with
    absolute paths made relative to the repository or cut to their last component.
    """
    path = Path(path)
    meta = config_to_dict({"format": FORMAT, "config": net.config.to_dict(), **info},
                          outside="name")
    # on the host: a file written from a GPU run loads anywhere
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in net.state_dict().items()}
    header = {"avio": json.dumps(meta, sort_keys=True)}
    atomic_write_with(path, lambda tmp: save_file(tensors, tmp, metadata=header))
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    atomic_write_with(path.with_suffix(".json"), lambda tmp: Path(tmp).write_text(text))


PHASE_KEYS = ("steps", "planned_steps", "wall_seconds", "final", "stopped_by", "recent_metrics",
              "init_weights", "train_config")


def _phase_entry(meta: dict[str, Any], name: str) -> dict[str, Any]:
    return {"name": name, **{k: meta[k] for k in PHASE_KEYS if k in meta}}


def weights_phases(meta: dict[str, Any]) -> list[dict[str, Any]]:
    """The training phases a weights file went through (a file without ``phases`` is one)."""
    return list(meta.get("phases") or [_phase_entry(meta, meta.get("phase_name", "phase 1"))])


def lineage_totals(phases: list[dict[str, Any]]) -> dict[str, Any]:
    """``total_steps`` and ``total_wall_seconds`` summed over ``phases``."""
    return {"total_steps": sum(int(ph.get("steps", 0)) for ph in phases),
            "total_wall_seconds": round(sum(float(ph.get("wall_seconds", 0.0))
                                            for ph in phases), 1)}


def phase_lineage(run: dict[str, Any], name: str, init: dict[str, Any] | None = None
                  ) -> dict[str, Any]:
    """``phases``, ``total_steps`` and ``total_wall_seconds`` of a training run's weights.

    ``run`` is the run's own metadata, ``init`` that of the weights it started from (None for a
    fresh start): its phases (or, for a file without them, the file itself as one phase) come
    first, so a fine-tuned file says how all its steps were spent.
    """
    earlier = weights_phases(init) if init is not None else []
    phases = [*earlier, _phase_entry(run, name)]
    return {"phase_name": name, "phases": phases, **lineage_totals(phases)}


def next_phase_name(init: dict[str, Any] | None) -> str:
    """``phase<N+1>`` after the highest-numbered phase of ``init`` (``phase1`` from scratch)."""
    if init is None:
        return "phase1"
    phases = init.get("phases") or [{}]
    nums = [int(m.group(1)) for ph in phases
            if (m := re.match(r"phase\s*(\d+)", str(ph.get("name", ""))))]
    return f"phase{max(nums, default=len(phases)) + 1}"


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata stored inside a safetensors weights file."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(path, "weights file not found")
    try:
        with safe_open(str(path), framework="pt") as fh:
            header = fh.metadata() or {}
    except (SafetensorError, OSError) as exc:
        raise WeightsError(path, f"not a safetensors file: {exc}") from exc
    if "avio" not in header:
        raise WeightsError(path, "no avio metadata (not an avio front-end weights file)")
    try:
        meta = json.loads(header["avio"])
    except json.JSONDecodeError as exc:
        raise WeightsError(path, f"corrupt avio metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise WeightsError(path, "corrupt avio metadata (not a JSON object)")
    if meta.get("format") != FORMAT:
        raise WeightsError(path, f"format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def load_frontend(path: str | Path) -> FrontendNet:
    """Build the network described by a weights file and load its parameters (eval mode)."""
    path = Path(path)
    meta = read_metadata(path)
    try:
        net = FrontendNet(FrontendConfig.from_dict(meta["config"]))
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise WeightsError(path, f"bad network config in the metadata ({exc})") from None
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise WeightsError(path, f"corrupt weights: {exc}") from None
    expected = net.state_dict()
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    bad = [k for k in expected if k in tensors and tensors[k].shape != expected[k].shape]
    if missing or extra or bad:
        raise WeightsError(path, f"weights do not match the config: missing {missing[:3]}, "
                                 f"unexpected {extra[:3]}, wrong shape {bad[:3]}")
    net.load_state_dict(tensors)
    return net.eval()


def default_weights_path() -> Path:
    """The shipped CPU-preset weights inside the package."""
    return Path(__file__).resolve().parents[1] / "weights" / "frontend_cpu.safetensors"
