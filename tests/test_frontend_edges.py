"""The edge interface rejects inconsistent shapes, bad indices and out-of-range confidences."""

from __future__ import annotations

import pytest
import torch

from avio.frontend.edges import EdgeSet, PatchSet


def _patches() -> PatchSet:
    return PatchSet(torch.tensor([0, 0, 1]), torch.rand(3, 2) * 100, torch.full((3,), 0.5))


def test_valid_edge_set_properties() -> None:
    p = _patches()
    e = EdgeSet(p, torch.tensor([0, 2]), torch.tensor([1, 0]), torch.zeros(2, 2),
                torch.ones(2, 2), torch.full((2, 2), 0.3))
    assert len(e) == 2 and len(p) == 3
    assert e.edge_src.tolist() == [0, 1]
    assert e.patch_uv is p.uv and e.inv_depth is p.inv_depth and e.patch_frame is p.frame


def test_invalid_edge_sets_raise() -> None:
    p = _patches()
    ok = dict(edge_patch=torch.tensor([0, 1]), edge_dst=torch.tensor([1, 1]),
              init_uv=torch.zeros(2, 2), target_uv=torch.zeros(2, 2),
              confidence=torch.full((2, 2), 0.5))
    with pytest.raises(ValueError, match="target_uv"):
        EdgeSet(p, **{**ok, "target_uv": torch.zeros(3, 2)})
    with pytest.raises(ValueError, match="outside the patch set"):
        EdgeSet(p, **{**ok, "edge_patch": torch.tensor([0, 3])})
    with pytest.raises(ValueError, match="confidence"):
        EdgeSet(p, **{**ok, "confidence": torch.ones(2, 2)})
    with pytest.raises(ValueError, match="inconsistent patch shapes"):
        PatchSet(torch.tensor([0]), torch.zeros(2, 2), torch.zeros(1))
