"""(C) Correspondence predictor: per edge, a 2-D flow correction and a 2-D confidence.

An *edge* links a patch (anchored in its source frame) to a target frame. Its inputs are the
correlation of the patch's matching features with the target's feature pyramid around the
current reprojection (2 levels, radius 3), and the patch's context feature; edges then exchange
information with the same patch's edges to neighbouring target frames and through soft
aggregation over the same patch and over the same frame pair (DPVO's update operator).
Unlike DPVO there is **no hidden state**: each call starts from the inputs alone, so a call does
not depend on earlier calls (the Adaptive-VIO change).

Correlation detail: the 3x3 patch is moved as a rigid block (its target footprint is the
reprojected centre plus integer offsets), so all correlations of one edge and level read one
9x9 grid. At the coarse level the footprint is one coarse pixel per patch pixel. Inference
(no autograd) runs the same function in C++ (``cpp_factors/include/avio_cpp/correlation.hpp``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import nn

from avio.errors import AvioError, ConfigError
from avio.learning.patchify import patch_offsets


def feature_pyramid(fmap: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """Matching features (F,C,h,w) -> list of ``levels`` maps, each average-pooled by 2."""
    out = [fmap]
    for _ in range(levels - 1):
        out.append(nn.functional.avg_pool2d(out[-1], 2))
    return out


BACKENDS = ("auto", "torch", "cpp")


@functools.cache
def cpp_available() -> bool:
    """Whether the C++ extension ``avio._cpp`` imports (a checkout on PYTHONPATH without a
    build, or a build for another Python, has none: ``auto`` then runs the torch code)."""
    try:
        from avio import _cpp  # noqa: F401
    except ImportError:
        return False
    return True


def correlation_path(device: str | torch.device = "cpu") -> str:
    """Which code ``backend="auto"`` runs at inference on ``device``: ``cpp`` or ``torch``
    (what a log says about a machine)."""
    return "cpp" if torch.device(device).type == "cpu" and cpp_available() else "torch"


def correlation(gmap: torch.Tensor, pyramid: list[torch.Tensor], edge_patch: torch.Tensor,
                edge_dst: torch.Tensor, coords: torch.Tensor, radius: int = 3,
                patch_radius: int = 1, backend: str = "auto") -> torch.Tensor:
    """Correlation features (E, levels * K * (2*radius+1)^2) for every edge.

    ``gmap`` (P,C,K) are the patches' matching features (K = (2*patch_radius+1)^2), ``coords``
    (E,2) the current reprojection of each patch centre into frame ``edge_dst`` in level-0
    feature pixels. ``backend="auto"`` runs the C++ kernel ``avio._cpp.correlation`` (same
    numbers, ~10x faster on 1 thread) when no gradient is needed, all inputs are float32 on
    the CPU and the extension imports, else the differentiable torch code (on a GPU always);
    ``"torch"`` / ``"cpp"`` force one (tests).
    """
    if backend not in BACKENDS:
        raise ConfigError(f"correlation backend {backend!r}; choose from {list(BACKENDS)}")
    tensors = [gmap, coords, *pyramid]
    fast = all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
    fast = fast and (backend == "cpp" or cpp_available())
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    if backend == "cpp" and (needs_grad or not fast):
        raise ConfigError("correlation backend 'cpp' needs float32 CPU inputs and no autograd")
    if backend == "cpp" or (backend == "auto" and fast and not needs_grad):
        return _correlation_cpp(gmap, pyramid, edge_patch, edge_dst, coords, radius,
                                patch_radius)
    return _correlation_torch(gmap, pyramid, edge_patch, edge_dst, coords, radius, patch_radius)


def _correlation_cpp(gmap: torch.Tensor, pyramid: list[torch.Tensor], edge_patch: torch.Tensor,
                     edge_dst: torch.Tensor, coords: torch.Tensor, radius: int,
                     patch_radius: int) -> torch.Tensor:
    """The C++ kernel on zero-copy numpy views; as many threads as torch uses."""
    # Imported here: training runs the torch path and needs no C++ build (a checkout on
    # PYTHONPATH, as torchrun's workers see it, trains without one).
    from avio import _cpp

    if not hasattr(_cpp, "correlation"):
        raise AvioError(f"{_cpp.__file__} has no correlation kernel: rebuild avio._cpp")

    def arr(t: torch.Tensor, dtype: torch.dtype) -> np.ndarray:
        return t.detach().to(dtype).contiguous().numpy()

    out = _cpp.correlation(arr(gmap, torch.float32), [arr(f, torch.float32) for f in pyramid],
                           arr(edge_patch, torch.int64), arr(edge_dst, torch.int64),
                           arr(coords, torch.float32), radius, patch_radius,
                           torch.get_num_threads())
    return torch.from_numpy(out)


def pair_words(t: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """``t`` rounded to bfloat16 with its channel axis ``dim`` (even length C) folded into C/2
    int32 words, channel 2c in each word's low half: the layout of
    :func:`correlation_bf16` (``cpp_factors/include/avio_cpp/correlation_bf16.hpp``)."""
    c = t.shape[dim]
    if c % 2:
        raise ConfigError(f"bfloat16 channel pairs need an even channel count, got {c}")
    b = t.to(torch.bfloat16)
    b = b.reshape(*t.shape[:dim], c // 2, 2, *t.shape[dim + 1:]).movedim(dim + 1, -1)
    shape = b.shape[:-1]
    return b.contiguous().view(-1).view(torch.int32).view(shape)


def bf16_correlation_available() -> bool:
    """Whether the C++ bfloat16 correlation runs natively here (AVX-512 BF16): only then does
    the bfloat16 front end read its correlation in bfloat16."""
    if not cpp_available():
        return False
    from avio import _cpp

    return hasattr(_cpp, "correlation_bf16") and bool(_cpp.correlation_bf16_native())


def correlation_bf16(gmap_words: torch.Tensor, pyramid_words: list[torch.Tensor],
                     edge_patch: torch.Tensor, edge_dst: torch.Tensor, coords: torch.Tensor,
                     radius: int = 3, patch_radius: int = 1, out: torch.Tensor | None = None
                     ) -> torch.Tensor:
    """:func:`correlation` on bfloat16 features (:func:`pair_words` of ``gmap`` and of every
    level), as bfloat16 rows (E, dim): into ``out``'s first E rows where given (a padded batch
    the caller zeroed past E), else a new tensor. The products are exact and summed in float32;
    only the rounding of the inputs and of the output differ from the float32 kernel. CPU,
    no autograd; the C++ kernel, as many threads as torch uses."""
    from avio import _cpp

    rows = _cpp.correlation_bf16(
        gmap_words.numpy(), [w.numpy() for w in pyramid_words], edge_patch.contiguous().numpy(),
        edge_dst.contiguous().numpy(), coords.detach().float().contiguous().numpy(), radius,
        patch_radius, torch.get_num_threads(), True,
        None if out is None else out.view(torch.int16).numpy())
    # the kernel's array (out's own memory where given), its bits viewed as bfloat16
    return torch.from_numpy(rows).view(torch.bfloat16)[:edge_patch.numel()]


def _correlation_torch(gmap: torch.Tensor, pyramid: list[torch.Tensor],
                       edge_patch: torch.Tensor, edge_dst: torch.Tensor, coords: torch.Tensor,
                       radius: int = 3, patch_radius: int = 1) -> torch.Tensor:
    """The reference (differentiable) correlation; see :func:`correlation`.

    Bilinear interpolation commutes with the dot product, so features are read
    at integer positions only (per edge one (2*span+2)^2 window, gathered as contiguous row
    segments of a zero-padded channels-last map) and the dot products are interpolated
    afterwards: the same numbers as sampling bilinearly first (zero outside the map), 1.7x
    faster on the CPU.
    """
    n_edges = edge_patch.numel()
    c = gmap.shape[1]
    span = radius + patch_radius
    side = 2 * span + 1
    s1 = side + 1  # integer window that covers the bilinear footprint of the side x side grid
    win = patch_offsets(radius, coords.device).long()  # (W,2)
    offs = patch_offsets(patch_radius, coords.device).long()  # (K,2)
    xy = offs[:, None, :] + win[None, :, :] + span  # (K,W,2) position in the grid
    sel = (xy[..., 1] * side + xy[..., 0]).reshape(-1)  # (K*W,)
    g = gmap[edge_patch].transpose(1, 2)  # (E,K,C)
    k = g.shape[1]
    rows = torch.arange(s1, device=coords.device)
    feats = []
    for level, fl in enumerate(pyramid):
        n_frames, ch, h, w = fl.shape
        pad = s1  # a window starting anywhere outside is clamped into pure padding
        cl = nn.functional.pad(fl, (pad, pad, pad, pad)).permute(0, 2, 3, 1).contiguous()
        H, W = h + 2 * pad, w + 2 * pad
        # Row segment r = the s1 * C floats starting at element r * C of the flat map.
        segments = cl.view(-1).as_strided((n_frames * H * W - s1 + 1, s1 * ch), (ch, 1))
        centre = coords / (2**level)
        x0, y0 = torch.floor(centre[:, 0]), torch.floor(centre[:, 1])
        ax = (centre[:, 0] - x0).view(-1, 1, 1, 1)
        ay = (centre[:, 1] - y0).view(-1, 1, 1, 1)
        xs = (x0.long() - span + pad).clamp(0, W - s1)
        ys = (y0.long() - span + pad).clamp(0, H - s1)
        ridx = ((edge_dst[:, None] * H + ys[:, None] + rows[None]) * W + xs[:, None]).reshape(-1)
        window = segments.index_select(0, ridx).view(n_edges, s1 * s1, ch)
        dots = torch.bmm(g, window.transpose(1, 2)).view(n_edges, k, s1, s1)
        top = torch.lerp(dots[..., :-1, :-1], dots[..., :-1, 1:], ax)
        bottom = torch.lerp(dots[..., 1:, :-1], dots[..., 1:, 1:], ax)
        grid = torch.lerp(top, bottom, ay).reshape(n_edges, k, side * side)
        feats.append(grid.gather(2, sel.view(1, k, -1).expand(n_edges, k, -1))
                     .reshape(n_edges, k * win.shape[0]))  # explicit size: E may be 0
    return torch.cat(feats, -1) / math.sqrt(c)


def neighbor_edges(edge_patch: torch.Tensor, edge_dst: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """For each edge (k, j): index of edge (k, j-1) and of (k, j+1), or -1 where absent."""
    m = int(edge_dst.max().item()) + 3 if edge_dst.numel() else 3
    key = edge_patch * m + edge_dst + 1
    order = torch.argsort(key)
    sk = key[order]

    def find(q: torch.Tensor) -> torch.Tensor:
        pos = torch.searchsorted(sk, q).clamp(max=max(sk.numel() - 1, 0))
        hit = sk[pos] == q if sk.numel() else torch.zeros_like(q, dtype=torch.bool)
        return torch.where(hit, order[pos], torch.full_like(q, -1))

    return find(key - 1), find(key + 1)


class SoftAggregate(nn.Module):
    """Softmax-weighted pooling of edge features over a group, broadcast back to each edge."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.f, self.g, self.h = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
        _, inv = torch.unique(group, return_inverse=True)
        n = int(inv.max().item()) + 1 if inv.numel() else 0
        idx = inv[:, None].expand_as(x)
        logits = self.g(x)
        gmax = x.new_full((n, x.shape[1]), -torch.inf).scatter_reduce(
            0, idx, logits, "amax", include_self=True)
        # index_select, not advanced indexing: the same rows, ~4x faster on the CPU
        w = torch.exp(logits - gmax.index_select(0, inv).detach())
        wsum = x.new_zeros(n, x.shape[1]).index_add(0, inv, w)
        y = x.new_zeros(n, x.shape[1]).index_add(0, inv, self.f(x) * w) / wsum
        return self.h(y).index_select(0, inv)


class CorrespondencePredictor(nn.Module):
    """Edge inputs -> flow delta (E,2) in feature pixels and confidence (E,2) in (0,1)."""

    def __init__(self, corr_dim: int, context_dim: int, dim: int) -> None:
        super().__init__()
        self.corr_mlp = nn.Sequential(
            nn.Linear(corr_dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim),
            nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))
        self.context = nn.Linear(context_dim, dim)
        self.norm = nn.LayerNorm(dim)
        self.prev = nn.Sequential(nn.ReLU(), nn.Linear(dim, dim))
        self.next = nn.Sequential(nn.ReLU(), nn.Linear(dim, dim))
        self.agg_patch = SoftAggregate(dim)
        self.agg_pair = SoftAggregate(dim)
        self.gate = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.Sigmoid())
        self.res = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.ReLU(inplace=True),
                                 nn.Linear(dim, dim))
        self.delta = nn.Sequential(nn.ReLU(), nn.Linear(dim, 2))
        self.conf = nn.Sequential(nn.ReLU(), nn.Linear(dim, 2))
        nn.init.zeros_(self.delta[1].weight)
        nn.init.zeros_(self.delta[1].bias)

    def forward(self, corr: torch.Tensor, context: torch.Tensor, edge_patch: torch.Tensor,
                edge_src: torch.Tensor, edge_dst: torch.Tensor, conf_head_only: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``corr`` (E,corr_dim), ``context`` (E,context_dim) of each edge's patch; frame ids.
        ``conf_head_only``: see :meth:`refine`."""
        return self.refine(self.embed(corr, context), edge_patch, edge_src, edge_dst,
                           conf_head_only)

    def embed(self, corr: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """Each edge's own features (E,dim), before any message between edges: the part a
        caller may keep for an edge whose correlation did not change."""
        return self.norm(self.context(context) + self.corr_mlp(corr))

    def refine(self, x: torch.Tensor, edge_patch: torch.Tensor, edge_src: torch.Tensor,
               edge_dst: torch.Tensor, conf_head_only: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Messages between the edges of a patch and of a frame pair, then the heads. With
        ``conf_head_only`` the confidences' gradient reaches the confidence layer alone (the
        same values)."""
        ip, inx = neighbor_edges(edge_patch, edge_dst)
        e = x.shape[0]  # a missing neighbour (-1) reads the zero row appended at index e
        ip, inx = torch.where(ip < 0, e, ip), torch.where(inx < 0, e, inx)
        zero = x.new_zeros(1, x.shape[1])
        x = x + self.prev(torch.cat([x, zero]).index_select(0, ip))
        x = x + self.next(torch.cat([x, zero]).index_select(0, inx))
        x = x + self.agg_patch(x, edge_patch)
        pair = edge_src * (int(edge_dst.max().item()) + 1 if edge_dst.numel() else 1) + edge_dst
        x = x + self.agg_pair(x, pair)
        x = x + self.gate(x) * self.res(x)
        return self.delta(x), torch.sigmoid(self.conf(x.detach() if conf_head_only else x))


def calibration_bce(confidence: torch.Tensor, error: torch.Tensor, scale_px: float,
                    mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean BCE of the confidences (E,2) against exp(-|error| / ``scale_px``) per axis (the
    error a constant), over the edges (weighted by ``mask`` (E,) when given): the confidence
    head's calibration target. Pre-training scores it against the true error, online learning
    against the residual to the optimised solution."""
    target = torch.exp(-error.detach().abs() / scale_px)
    bce = nn.functional.binary_cross_entropy(confidence.clamp(1e-6, 1 - 1e-6), target,
                                             reduction="none").mean(-1)
    return bce.mean() if mask is None else (bce * mask).sum() / mask.sum()
