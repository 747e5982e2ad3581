"""(B) Patch sampling: choose 3x3 patch centres per frame and read features there bilinearly.

Centres are chosen at feature resolution (1/4 of the network input), either uniformly at random
or biased to strong image gradients (DPVO: draw several candidates, keep the strongest).
Sampling is differentiable in the feature maps and in the coordinates (``grid_sample``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as fn

from avio.errors import ConfigError, SamplingError
from avio.learning.encoder import STRIDE


def bilinear_sample(fmap: torch.Tensor, frame: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Features of frames ``frame`` (N,) at feature-pixel coordinates ``uv`` (N,K,2).

    ``fmap`` is (F,C,h,w); returns (N,C,K). Points outside the map read zeros.
    """
    n_frames, c, h, w = fmap.shape
    n, k = uv.shape[:2]
    scale = uv.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    grid = uv * scale - 1.0
    if n == 0:
        return fmap.new_zeros(0, c, k)
    # one grid_sample call: points grouped by frame into a padded (F, Nmax, K, 2) grid
    order = torch.argsort(frame, stable=True)
    counts = torch.bincount(frame, minlength=n_frames)
    starts = torch.cumsum(counts, 0) - counts
    fr = frame[order]
    slot = torch.arange(n, device=frame.device) - starts[fr]
    nmax = int(counts.max().item())
    padded = grid.new_full((n_frames, nmax, k, 2), 2.0)  # outside: reads zero
    padded[fr, slot] = grid[order]
    s = fn.grid_sample(fmap, padded, mode="bilinear", align_corners=True)  # (F,C,Nmax,K)
    flat = s.permute(0, 2, 1, 3).reshape(n_frames * nmax, c, k)
    pos = torch.empty_like(frame)
    pos[order] = fr * nmax + slot
    return flat.index_select(0, pos)


def patch_offsets(radius: int, device: torch.device | None = None) -> torch.Tensor:
    """Integer (dx, dy) offsets of a (2r+1)^2 patch, row-major, as a float (K,2) tensor."""
    r = torch.arange(-radius, radius + 1, dtype=torch.float32, device=device)
    dy, dx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([dx.reshape(-1), dy.reshape(-1)], -1)


def sample_patches(fmap: torch.Tensor, frame: torch.Tensor, centers: torch.Tensor,
                   radius: int) -> torch.Tensor:
    """Patches (P, C, K) of side 2r+1 around ``centers`` (P,2) in frames ``frame`` (P,)."""
    offs = patch_offsets(radius, fmap.device)
    return bilinear_sample(fmap, frame, centers[:, None, :] + offs[None])


def gradient_score(image: torch.Tensor) -> torch.Tensor:
    """Network-input images (B,1,H,W) -> gradient magnitude pooled to feature size (B,H/4,W/4)."""
    gx = image[..., :, 2:] - image[..., :, :-2]
    gy = image[..., 2:, :] - image[..., :-2, :]
    mag = fn.pad(gx.abs(), (1, 1, 0, 0)) + fn.pad(gy.abs(), (0, 0, 1, 1))
    return fn.avg_pool2d(mag, STRIDE)[:, 0]


def select_centers(score: torch.Tensor, n: int, mode: str, generator: torch.Generator | None = None,
                   valid: torch.Tensor | None = None, margin: int = 2,
                   candidates_per_patch: int = 3) -> torch.Tensor:
    """Choose ``n`` integer patch centres (n,2) as (u, v) on a (h,w) feature grid.

    ``mode`` is ``"random"`` (uniform) or ``"gradient"`` (of ``candidates_per_patch * n`` uniform
    candidates keep the ``n`` with the largest ``score``). ``valid`` (h,w) bool restricts the
    choice (e.g. to pixels with ground-truth depth); ``margin`` keeps patches off the border.
    Raises SamplingError when fewer than ``n`` admissible pixels exist.
    """
    h, w = score.shape
    ok = torch.zeros(h, w, dtype=torch.bool, device=score.device)
    ok[margin : h - margin, margin : w - margin] = True
    if valid is not None:
        ok &= valid
    idx = ok.reshape(-1).nonzero(as_tuple=True)[0]
    if idx.numel() < n:
        raise SamplingError(f"only {idx.numel()} admissible patch centres for {n} patches")
    if mode == "random":
        perm = torch.randperm(idx.numel(), generator=generator)[:n]
        pick = idx[perm.to(idx.device)]
    elif mode == "gradient":
        m = min(idx.numel(), candidates_per_patch * n)
        perm = torch.randperm(idx.numel(), generator=generator)[:m]
        cand = idx[perm.to(idx.device)]
        top = torch.topk(score.reshape(-1)[cand], n).indices
        pick = cand[top]
    else:
        raise ConfigError(f"unknown patch selection mode {mode!r}")
    return torch.stack([(pick % w).float(), (pick // w).float()], -1)
