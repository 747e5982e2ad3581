"""Random inputs of the correlation kernels (float32 and bfloat16 tests share them)."""

from __future__ import annotations

import torch

from avio.learning.correspondence import feature_pyramid


def correlation_problem(seed: int, n_frames: int, c: int, h: int, w: int, n_patches: int,
                        n_edges: int, levels: int, k: int, margin: float) -> tuple:
    """Random float32 inputs; coords spread from ``margin`` outside the map to inside."""
    g = torch.Generator().manual_seed(seed)
    pyr = feature_pyramid(torch.randn(n_frames, c, h, w, generator=g), levels)
    gmap = torch.randn(n_patches, c, k, generator=g)
    ep = torch.randint(0, n_patches, (n_edges,), generator=g)
    ed = torch.randint(0, n_frames, (n_edges,), generator=g)
    lo = torch.tensor([-margin, -margin])
    coords = lo + torch.rand(n_edges, 2, generator=g) * (torch.tensor([w, h]) + 2 * margin)
    coords[: n_edges // 4] = coords[: n_edges // 4].round()  # integer centres (weight 0)
    return gmap, pyr, ep, ed, coords
