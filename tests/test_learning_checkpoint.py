"""Checkpoints and shipped weights: atomic round trips and clear errors on bad files."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from avio.errors import WeightsError
from avio.learning.checkpoint import (
    default_weights_path,
    export_weights,
    load_checkpoint,
    load_frontend,
    read_metadata,
    save_checkpoint,
)
from avio.learning.frontend_net import FrontendConfig, FrontendNet

TINY = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 4, 100)


def test_export_load_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = FrontendNet(TINY)
    path = tmp_path / "w.safetensors"
    export_weights(net, path, {"steps": 7})
    meta = read_metadata(path)
    assert meta["steps"] == 7 and meta["config"]["name"] == "tiny"
    assert (tmp_path / "w.json").is_file()
    net2 = load_frontend(path)
    for (k, a), (_, b) in zip(net.state_dict().items(), net2.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_bad_weights_raise(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="not found"):
        load_frontend(tmp_path / "none.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a tensor file")
    with pytest.raises(WeightsError):
        load_frontend(junk)
    path = tmp_path / "w.safetensors"
    export_weights(FrontendNet(TINY), path, {})
    tensors = load_file(str(path))
    tensors.pop(next(iter(tensors)))
    meta = {"avio": '{"format": "avio-frontend-v1", "config": ' + __import__("json").dumps(
        TINY.to_dict()) + "}"}
    save_file(tensors, str(path), metadata=meta)
    with pytest.raises(WeightsError, match="missing"):
        load_frontend(path)


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    state = {"step": 3, "w": torch.arange(4.0)}
    save_checkpoint(tmp_path / "c.pt", state)
    back = load_checkpoint(tmp_path / "c.pt")
    assert back["step"] == 3 and torch.equal(back["w"], state["w"])
    (tmp_path / "bad.pt").write_bytes(b"\x00\x01")
    with pytest.raises(WeightsError):
        load_checkpoint(tmp_path / "bad.pt")


def test_shipped_weights_load_and_are_small() -> None:
    path = default_weights_path()
    if not path.is_file():
        pytest.skip("shipped weights not exported yet")
    assert path.stat().st_size < 20e6
    net = load_frontend(path)
    meta = read_metadata(path)
    assert net.config.name == "cpu" and meta["total_steps"] > 0
    # the lineage adds up: every training step of every phase counted once
    assert meta["total_steps"] == sum(int(ph.get("steps", 0)) for ph in meta["phases"])
