"""Uniform averages of front-end weight files (a "model soup"), with their lineage.

Averaging a fine-tuned file with the file it started from (same config, one basin) keeps
part of what each learned; the result's ``phases`` are the union of the inputs' phases plus one
zero-step entry that names the inputs, so ``total_steps`` still counts every training step once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from avio.errors import ConfigError, WeightsError
from avio.learning.checkpoint import (
    lineage_totals,
    load_frontend,
    read_metadata,
    weights_phases,
)
from avio.learning.frontend_net import FrontendNet


def average_frontends(paths: list[str | Path]) -> FrontendNet:
    """The network whose every floating-point tensor is the mean of those in ``paths``.

    All files must share one config (WeightsError naming the first that differs).
    """
    if len(paths) < 2:
        raise ConfigError("averaging needs at least two weight files")
    nets = [load_frontend(p) for p in paths]
    ref = nets[0].config.to_dict()
    for p, net in zip(paths[1:], nets[1:], strict=True):
        if net.config.to_dict() != ref:
            raise WeightsError(p, f"config {net.config.to_dict()} differs from {paths[0]}'s {ref}")
    states = [n.state_dict() for n in nets]
    avg = {k: torch.stack([s[k].float() for s in states]).mean(0).to(v.dtype)
           if v.is_floating_point() else v for k, v in states[0].items()}
    out = FrontendNet(nets[0].config)
    out.load_state_dict(avg)
    return out.eval()


def average_lineage(paths: list[str | Path], name: str) -> dict[str, Any]:
    """Metadata of the average: the inputs' phases (each once, by name) + a zero-step phase."""
    metas = [read_metadata(p) for p in paths]
    phases: list[dict[str, Any]] = []
    seen: set[str] = set()
    for m in metas:
        for ph in weights_phases(m):
            if ph.get("name") not in seen:
                seen.add(ph.get("name"))
                phases.append(ph)
    inputs = [m.get("phase_name", Path(p).name) for m, p in zip(metas, paths, strict=True)]
    phases.append({"name": name, "steps": 0, "wall_seconds": 0.0, "averaged": inputs})
    return {"phase_name": name, "phases": phases, "averaged": inputs, **lineage_totals(phases)}
