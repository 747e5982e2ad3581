"""The learned front end on a window: encode frames once, predict edges on demand.

Images come in at full resolution; the network sees them at a working size no larger than
``max_input_size`` (default: the weights' ``input_width x input_height``): larger images are
shrunk (INTER_AREA, aspect kept), smaller ones are used as they are, never enlarged (either way
rounded to multiples of 8, which the encoder needs). All coordinates crossing this interface
are full-resolution pixels. Each ``predict`` call is independent of the previous ones (no hidden
state); ``iterations > 1`` re-reads the correlation at the previous call's targets (what the
VIO loop does between Gauss-Newton steps, minus the solver).

On a ``device`` other than the CPU the network, the feature store, the edge cache and every
intermediate live there; the interface stays on the host: frames come in as numpy, patches and
edges as CPU tensors, and patch centres, targets and confidences go back as CPU tensors (the
one crossing, at the end of each public method). On the CPU every move is a no-op.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from avio.devices import is_cpu, resolve_device, to_device
from avio.errors import ArgumentError, ConfigError
from avio.frontend.edges import EdgeSet, PatchSet
from avio.frontend.onnx_encoder import OnnxEncoder
from avio.frontend.precision import LowPrecisionCopy, resolve_precision
from avio.learning.checkpoint import default_weights_path, load_frontend
from avio.learning.correspondence import bf16_correlation_available, correlation_bf16, pair_words
from avio.learning.encoder import STRIDE, normalize_image
from avio.learning.frontend_net import FrameFeatures, FrontendNet
from avio.learning.patchify import gradient_score, select_centers

CONF_EPS = 1e-4
# "onnx": the encoder under ONNX Runtime (about 2x faster on a CPU, same numbers to ~2e-6);
# "torch": the torch module itself
ENCODER_RUNTIMES = ("onnx", "torch")
# Every edge's correlation is read afresh on every call by default (0). With a tolerance, an
# edge whose start moved at most that many full-resolution pixels (per axis) since its
# correlation was read keeps it: 76 % of the edges on MH_01 at 2 px, 1.2x the frames/s. But
# one read of the predictor keeps about half of its start's error along the epipolar line
# (avio.eval.anchoring), and a kept correlation freezes that share: at 2 px the held-out
# synthetic rows' SE(3) ATE is 1.36x the default's (docs/speed.md, fourteenth round).
DEFAULT_EDGE_REUSE_PX = 0.0


def default_encoder_runtime(device: torch.device, runtime: str | None) -> str:
    """The encoder runtime on ``device``: ``runtime`` where given (ONNX Runtime on the CPU
    only: a ConfigError elsewhere), else ONNX Runtime on the CPU and the torch module on any
    other device."""
    if runtime is None:
        return "onnx" if is_cpu(device) else "torch"
    if runtime not in ENCODER_RUNTIMES:
        raise ConfigError(f"encoder runtime {runtime!r}; choose from {list(ENCODER_RUNTIMES)}")
    if runtime == "onnx" and not is_cpu(device):
        raise ConfigError(f"the ONNX Runtime encoder runs on the CPU only; on {device} use "
                          "--encoder-runtime torch (the default there)")
    return runtime


class FeatureStore:
    """Encoded frames in preallocated slots: a window's features are read in place, with no
    per-call copy (stacking ten frames' pyramids cost ~15 ms a call)."""

    def __init__(self, capacity: int = 16, pair_words: bool = False) -> None:
        self.capacity = capacity
        self.slot: dict[int, int] = {}
        self.score: dict[int, torch.Tensor] = {}
        self.pyramid: list[torch.Tensor] = []
        self.context: torch.Tensor | None = None
        # with pair_words, each level also as bfloat16 channel-pair words (C/2,h,w), what the
        # bfloat16 correlation reads (avio.learning.correspondence.pair_words)
        self.pair_words = pair_words
        self.words: list[torch.Tensor] = []

    def __len__(self) -> int:
        return len(self.slot)

    def __contains__(self, frame_id: int) -> bool:
        return frame_id in self.slot

    def add(self, frame_id: int, pyramid: list[torch.Tensor], context: torch.Tensor,
            score: torch.Tensor) -> None:
        """Store one frame's levels (C,h,w), context (Cc,h,w) and patch score."""
        shapes = [p.shape for p in pyramid] + [context.shape]
        if self.context is None or [p.shape[1:] for p in self.pyramid] + [
                self.context.shape[1:]] != shapes:
            if self.slot:
                raise ArgumentError("frame features differ in shape from the stored frames")
            self.pyramid = [p.new_empty((self.capacity, *p.shape)) for p in pyramid]
            self.context = context.new_empty((self.capacity, *context.shape))
            if self.pair_words:
                self.words = [p.new_empty((self.capacity, p.shape[0] // 2, *p.shape[1:]),
                                          dtype=torch.int32) for p in pyramid]
        slot = self.slot.get(frame_id)
        if slot is None:
            used = set(self.slot.values())
            slot = next((k for k in range(self.capacity) if k not in used), self.capacity)
            if slot == self.capacity:
                self._grow()
        for level, p in zip(self.pyramid, pyramid, strict=True):
            level[slot] = p
        if self.pair_words:
            for level, p in zip(self.words, pyramid, strict=True):
                level[slot] = pair_words(p, 0)
        self.context[slot] = context
        self.slot[frame_id], self.score[frame_id] = slot, score

    def _grow(self) -> None:
        """Double the capacity, keeping the stored frames in their slots."""
        self.pyramid = [torch.cat([p, torch.empty_like(p)]) for p in self.pyramid]
        self.words = [torch.cat([p, torch.empty_like(p)]) for p in self.words]
        self.context = torch.cat([self.context, torch.empty_like(self.context)])
        self.capacity *= 2

    def remove(self, frame_id: int) -> None:
        self.slot.pop(frame_id, None)
        self.score.pop(frame_id, None)

    def features(self) -> FrameFeatures:
        """Every slot (stored or free) as one batch; index it with :attr:`slot`."""
        return FrameFeatures(self.pyramid, self.context)


class EdgeCache:
    """Per-edge features of earlier predictions, by (source slot, patch of that frame, target
    slot), with the start they were computed at.

    The predictor has no hidden state: an edge's own features depend only on its patch, target
    frame and start, so an edge whose start moved less than a tolerance is not correlated again
    (the messages between edges and the heads still run on every edge).
    """

    def __init__(self) -> None:
        self.start: torch.Tensor | None = None  # (S, P, S, 2) feature px
        self.x: torch.Tensor | None = None  # (S, P, S, dim)
        self.valid: torch.Tensor | None = None  # (S, P, S) bool
        self.hits = self.edges = 0

    def fit(self, slots: int, patches: int, dim: int,
            device: torch.device | str = "cpu") -> None:
        """Room for ``slots`` frames of ``patches`` patches on ``device`` (emptied when it must
        grow)."""
        if self.valid is not None and self.valid.shape[0] >= slots and (
                self.valid.shape[1] >= patches and self.x.shape[-1] == dim):
            return
        p = max(patches, 64)
        self.start = torch.zeros((slots, p, slots, 2), device=device)
        self.x = torch.zeros((slots, p, slots, dim), device=device)
        self.valid = torch.zeros((slots, p, slots), dtype=torch.bool, device=device)

    def forget_frame(self, slot: int) -> None:
        """Drop every edge from or to ``slot`` (its frame left, or its patches changed)."""
        if self.valid is not None and slot < self.valid.shape[0]:
            self.valid[slot] = False
            self.valid[:, :, slot] = False

    def forget_source(self, slot: int) -> None:
        if self.valid is not None and slot < self.valid.shape[0]:
            self.valid[slot] = False


# bfloat16 calls run with their edge count rounded up to a multiple of this: oneDNN caches a
# primitive per matrix shape (~0.5 MB each), and a window's edge count changes every call, so
# unpadded calls grew the process by ~500 MB over MH_01 (docs/speed.md)
LOW_PRECISION_BUCKET = 256


def _bucket_pad(n: int) -> int:
    """Rows to add to ``n`` for the next multiple of LOW_PRECISION_BUCKET."""
    return (-n) % LOW_PRECISION_BUCKET


class LearnedFrontend:
    """Wraps :class:`FrontendNet` with per-frame feature caching and pixel-scale conversion."""

    name = "learned"
    # the network's confidences span a narrow range (median ~0.83, 90th percentile ~0.92) while
    # ranking errors well; cubing them as solver weights separates good from bad matches
    # (README, "Sharper confidence weights")
    confidence_power = 3.0

    def __init__(self, net: FrontendNet | None = None, weights: str | Path | None = None,
                 image_size: tuple[int, int] | None = None, iterations: int = 1,
                 max_input_size: tuple[int, int] | None = None,
                 encoder_runtime: str | None = None,
                 edge_reuse_px: float = DEFAULT_EDGE_REUSE_PX, precision: str = "fp32",
                 device: str | torch.device = "cpu") -> None:
        self.device = resolve_device(device)
        encoder_runtime = default_encoder_runtime(self.device, encoder_runtime)
        self.net = net if net is not None else load_frontend(weights or default_weights_path())
        self.net.eval().to(self.device)
        self.encoder_runtime = encoder_runtime
        if not edge_reuse_px >= 0:
            raise ConfigError(f"edge_reuse_px must be >= 0, got {edge_reuse_px}")
        # an edge whose start moved at most this (full-resolution px, per axis) since its
        # correlation was computed keeps that correlation (0: always recompute)
        self.edge_reuse_px = float(edge_reuse_px)
        self.edge_cache = EdgeCache()
        self._onnx: OnnxEncoder | None = None
        # "bf16": the frozen prediction's per-edge networks in bfloat16 (avio.frontend.precision)
        self.precision = resolve_precision(precision, self.device)
        self._low = LowPrecisionCopy(lambda: self.net.update) if self.precision == "bf16" else None
        cfg = self.net.config
        self.max_input_size = tuple(max_input_size or (cfg.input_width, cfg.input_height))
        if min(self.max_input_size) < 4 * STRIDE:
            raise ConfigError(f"max_input_size {self.max_input_size} is too small")
        self.image_size: tuple[int, int] | None = None
        self.input_size: tuple[int, int] | None = None
        if image_size is not None:
            self._set_image_size(tuple(image_size))
        self.iterations = iterations
        # a bfloat16 front end on a CPU with native bfloat16 also reads its correlation in
        # bfloat16 (1.8x faster than float32, then rounded anyway: docs/speed.md, fifteenth
        # round); the kernel pairs channels, so the matching features need an even count
        self._bf16_corr = (self._low is not None and is_cpu(self.device)
                           and self.net.config.match_dim % 2 == 0
                           and bf16_correlation_available())
        self.store = FeatureStore(pair_words=self._bf16_corr)
        # per frame id: (patch centres (n,2) feature px, their matching patches, context)
        self._patch_cache: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def _set_image_size(self, size: tuple[int, int]) -> None:
        """Fix the full-resolution size and the working size the network sees."""
        w, h = size
        f = min(1.0, self.max_input_size[0] / w, self.max_input_size[1] / h)
        self.image_size = (int(w), int(h))
        self.input_size = (max(16, 8 * round(w * f / 8)), max(16, 8 * round(h * f / 8)))

    def _adopt_size(self, size: tuple[int, int]) -> bool:
        """Take ``size`` (W, H) as the frames' size if none is set or no frame is stored (a
        new sequence may have another size); whether it was taken."""
        if self.image_size is None or (not len(self.store) and size != self.image_size):
            self._set_image_size(size)
            return True
        return False

    def _scale(self) -> torch.Tensor:
        """Feature pixels per full-resolution pixel along (u, v)."""
        if self.image_size is None or self.input_size is None:
            raise ArgumentError("no frame added yet (image size unknown)")
        w, h = self.image_size
        return torch.tensor([self.input_size[0] / w / STRIDE, self.input_size[1] / h / STRIDE],
                            device=self.device)

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ArgumentError(f"expected a grey uint8 image, got {image.dtype} {image.shape}")
        size = (image.shape[1], image.shape[0])
        if not self._adopt_size(size) and size != self.image_size:
            raise ArgumentError(f"frame size {size} differs from {self.image_size}")
        if size != self.input_size:
            image = cv2.resize(image, self.input_size, interpolation=cv2.INTER_AREA)
        x = torch.from_numpy(np.ascontiguousarray(image))[None].to(self.device)
        with torch.no_grad():
            f = self._encode(x)
            score = gradient_score(normalize_image(x))[0]
        self.store.add(int(frame_id), [p[0] for p in f.pyramid], f.context[0], score)
        self._patch_cache.pop(int(frame_id), None)
        self.edge_cache.forget_frame(self.store.slot[int(frame_id)])

    def prepare(self, image_size: tuple[int, int]) -> None:
        """Get ready for frames of ``image_size`` (W, H) before the first one arrives: export
        the encoder to ONNX Runtime and run it once at the working size. Without this the
        first frame pays it (~1 s: importing onnx, the export, the first run), which a live
        camera cannot wait for; trackers call it before their loop."""
        self._adopt_size(tuple(image_size))
        if self.encoder_runtime == "onnx":
            w, h = self.input_size
            with torch.no_grad():
                self._encode(torch.zeros((1, h, w), dtype=torch.uint8))

    def _encode(self, x: torch.Tensor) -> FrameFeatures:
        """The frozen encoder on (1,H,W) uint8, by the chosen runtime (exported on first use:
        constructing a front end stays cheap; :meth:`prepare` does it ahead of the frames)."""
        if self.encoder_runtime == "torch":
            return self.net.encode(x)
        if self._onnx is None:
            self._onnx = OnnxEncoder(self.net)
        return self._onnx(x)

    def remove_frame(self, frame_id: int) -> None:
        if int(frame_id) in self.store:
            self.edge_cache.forget_frame(self.store.slot[int(frame_id)])
        self.store.remove(int(frame_id))
        self._patch_cache.pop(int(frame_id), None)

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        """Gradient-biased patch centres (n,2) in full-resolution pixels."""
        score = self.store.score[int(frame_id)]
        centers = select_centers(score, n, "gradient", generator)
        return (centers / self._scale()).cpu()

    def _patch_features(self, patches: PatchSet, slot: torch.Tensor, scale: torch.Tensor,
                        feats: FrameFeatures
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Matching patches and context of ``patches``, sampled once per frame and patch set
        (a frame whose patch centres did not change since the last call reuses them), and each
        patch's index among its frame's patches."""
        dev = self.device
        if not len(patches):
            return None, None, torch.empty(0, dtype=torch.long, device=dev)
        frames, counts = torch.unique_consecutive(patches.frame, return_counts=True)
        runs = frames.tolist()
        if len(set(runs)) != len(runs):  # a frame's patches not in one run: by frame id
            frames, counts = torch.unique(patches.frame, return_counts=True)
            order = torch.argsort(patches.frame, stable=True)
        else:
            order = None
        uv = patches.uv if order is None else patches.uv[order]
        pieces = []
        for fid, sl in zip(frames.tolist(), torch.split(uv, counts.tolist()), strict=True):
            centers = sl.float() * scale
            hit = self._patch_cache.get(fid)
            if hit is None or hit[0].shape != centers.shape or not torch.equal(hit[0], centers):
                # sampled from this frame's maps alone: grid_sample over the whole store
                # would interpolate every slot for points that read only one
                k = self.store.slot[fid]
                one = FrameFeatures([lvl[k:k + 1] for lvl in feats.pyramid],
                                    feats.context[k:k + 1])
                g, c = self.net.patch_features(
                    one, torch.zeros(len(centers), dtype=torch.long, device=dev), centers)
                hit = self._patch_cache[fid] = (centers, g, c)
                self.edge_cache.forget_source(k)
            pieces.append(hit)
        gmap = torch.cat([h[1] for h in pieces])
        ctx = torch.cat([h[2] for h in pieces])
        local = torch.cat([torch.arange(n, device=dev) for n in counts.tolist()])
        if order is not None:  # back to the patches' own order
            inv = torch.empty_like(order)
            inv[order] = torch.arange(len(order), device=dev)
            gmap, ctx, local = gmap[inv], ctx[inv], local[inv]
        return gmap, ctx, local

    def _predict_reusing(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
                         pf: torch.Tensor, local: torch.Tensor, edge_patch: torch.Tensor,
                         dst: torch.Tensor, coords: torch.Tensor, rank: torch.Tensor,
                         scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One prediction where edges whose start barely moved keep their cached features; the
        targets of those are their cached start + the new delta."""
        cache, net = self.edge_cache, self.net
        cache.fit(self.store.capacity, int(local.max()) + 1, net.update.norm.normalized_shape[0],
                  self.device)
        # one flat index into the (S, P, S) cache: index_select and index_copy_ move the same
        # rows as advanced indexing on three axes, several times faster on the CPU
        _, n_p, n_s = cache.valid.shape
        flat = (pf[edge_patch] * n_p + local[edge_patch]) * n_s + dst
        starts, xs = cache.start.view(-1, 2), cache.x.view(-1, cache.x.shape[-1])
        old = starts.index_select(0, flat)
        hit = cache.valid.view(-1).index_select(0, flat) & (
            (old - coords).abs() <= self.edge_reuse_px * scale).all(-1)
        miss = (~hit).nonzero(as_tuple=True)[0]
        x = xs.index_select(0, flat)
        start = torch.where(hit[:, None], old, coords)
        if miss.numel():
            x.index_copy_(0, miss, self._embed(feats, gmap, ctx, edge_patch[miss], dst[miss],
                                               coords[miss]))
            m = flat.index_select(0, miss)
            starts.index_copy_(0, m, coords.index_select(0, miss))
            xs.index_copy_(0, m, x.index_select(0, miss))
            cache.valid.view(-1)[m] = True
        cache.hits += int(hit.sum())
        cache.edges += int(hit.numel())
        delta, conf = self._refine(x, pf, edge_patch, dst, rank)
        return start + delta, conf

    def _embed(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
               edge_patch: torch.Tensor, dst: torch.Tensor, coords: torch.Tensor
               ) -> torch.Tensor:
        """``FrontendNet.embed_edges`` (no gradient), in the front end's precision; float32
        out."""
        if self._low is None:
            return self.net.embed_edges(feats, gmap, ctx, edge_patch, dst, coords)
        return self._low_embed(feats, gmap, ctx, edge_patch, dst, coords)[:len(edge_patch)].float()

    def _low_embed(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
                   edge_patch: torch.Tensor, dst: torch.Tensor, coords: torch.Tensor
                   ) -> torch.Tensor:
        """The edges' own features in the low precision, padded to the bucket (the padding
        rows are of no edge): ``CorrespondencePredictor.embed`` with its context layer run once
        per patch rather than per edge (the same rows)."""
        low, dtype = self._low.get(), self._low.dtype
        n, pad = edge_patch.shape[0], _bucket_pad(edge_patch.shape[0])
        cfg = self.net.config
        if self._bf16_corr:
            corr = torch.empty((n + pad, cfg.corr_dim), dtype=dtype)
            corr[n:] = 0
            correlation_bf16(pair_words(gmap, 1), self.store.words, edge_patch, dst, coords,
                             cfg.corr_radius, cfg.patch_radius, out=corr)
        else:
            corr = self.net.edge_correlation(feats, gmap, edge_patch, dst, coords)
            corr = torch.cat([corr.to(dtype), corr.new_zeros((pad, corr.shape[1]), dtype=dtype)])
        rows = torch.cat([edge_patch, edge_patch.new_zeros(pad)])
        return low.norm(low.context(ctx.to(dtype)).index_select(0, rows) + low.corr_mlp(corr))

    def _refine(self, x: torch.Tensor, pf: torch.Tensor, edge_patch: torch.Tensor,
                dst: torch.Tensor, rank: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``FrontendNet.refine_edges`` (no gradient), in the front end's precision; float32
        out."""
        if self._low is None:
            return self.net.refine_edges(x, pf, edge_patch, dst, rank)
        pad = _bucket_pad(x.shape[0])
        x = torch.cat([x.to(self._low.dtype), x.new_zeros((pad, x.shape[1]),
                                                          dtype=self._low.dtype)])
        return self._low_refine(x, pf, edge_patch, dst, rank)

    def _low_refine(self, x: torch.Tensor, pf: torch.Tensor, edge_patch: torch.Tensor,
                    dst: torch.Tensor, rank: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_refine` of low-precision features ``x`` padded to the bucket: the padding
        edges get one patch of their own, one frame pair and no neighbours, so no real edge
        sees them."""
        src, dst_rank = self.net.edge_frames(pf, edge_patch, dst, rank)
        n = edge_patch.shape[0]
        pad = x.shape[0] - n
        if pad:
            fill = lambda t, v: torch.cat([t, t.new_full((pad,), v)])  # noqa: E731
            edge_patch = fill(edge_patch, int(edge_patch.max()) + 1)
            src, dst_rank = fill(src, int(src.max()) + 1), fill(dst_rank, int(dst_rank.max()) + 3)
        delta, conf = self._low.get().refine(x, edge_patch, src, dst_rank)
        return delta[:n].float(), conf[:n].float()

    def _slots(self, patches: PatchSet, edge_dst: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Feature-store slots of the patches' frames and of the edges' targets, and each
        slot's rank in time order (frame ids increase with time): built from the CPU inputs,
        returned on the front end's device."""
        ids = sorted(set(patches.frame.tolist()) | set(edge_dst.tolist()))
        missing = [i for i in ids if i not in self.store]
        if missing:
            raise KeyError(f"frames {missing} were never added")
        to_slot = torch.full((max(ids) + 1,), -1, dtype=torch.long)
        rank = torch.full((self.store.capacity,), -1, dtype=torch.long)
        for k, fid in enumerate(ids):
            to_slot[fid] = self.store.slot[fid]
            rank[self.store.slot[fid]] = k
        return tuple(t.to(self.device) for t in (to_slot[patches.frame], to_slot[edge_dst], rank))

    def _inputs(self, patches: PatchSet, edge_patch: torch.Tensor, start_uv: torch.Tensor
                ) -> tuple[PatchSet, torch.Tensor, torch.Tensor]:
        """The patches, edge patches and starts (full-resolution px) on the front end's
        device, the starts as float32 feature pixels."""
        dev = self.device
        return (to_device(patches, dev), edge_patch.to(dev),
                start_uv.to(dev).float() * self._scale())

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor, iterations: int | None = None) -> EdgeSet:
        iters = self.iterations if iterations is None else iterations
        pf, dst, rank = self._slots(patches, edge_dst)
        s = self._scale()
        dev_patches, edge_patch_d, coords = self._inputs(patches, edge_patch, init_uv)
        with torch.no_grad():
            feats = self.store.features()
            gmap, ctx, local = self._patch_features(dev_patches, pf, s, feats)
            conf = torch.full_like(coords, 0.5)
            if iters == 1 and self.edge_reuse_px > 0 and len(edge_patch):
                coords, conf = self._predict_reusing(feats, gmap, ctx, pf, local, edge_patch_d,
                                                     dst, coords, rank, s)
            else:
                for _ in range(iters):
                    if self._low is None:  # through net.predict: what distillation hooks
                        delta, conf = self.net.predict(feats, gmap, ctx, pf, edge_patch_d, dst,
                                                       coords, rank)
                    else:
                        delta, conf = self._low_refine(
                            self._low_embed(feats, gmap, ctx, edge_patch_d, dst, coords), pf,
                            edge_patch_d, dst, rank)
                    coords = coords + delta
        conf = conf.clamp(CONF_EPS, 1 - CONF_EPS)
        # back to the host, in the starts' float type: the crossing to the back end
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, (coords / s).to(init_uv),
                       conf.to(init_uv))

    def predict_differentiable(self, patches: PatchSet, edge_patch: torch.Tensor,
                               edge_dst: torch.Tensor, init_uv: torch.Tensor,
                               anchor: torch.nn.Module | None = None,
                               conf_head_only: bool = False
                               ) -> tuple[EdgeSet, torch.Tensor, torch.Tensor,
                                          torch.Tensor | None]:
        """One prediction of every edge whose targets (E,2, full-resolution px) and confidences
        (E,2) carry gradients into the correspondence predictor (online learning; the frozen
        encoder's features are constants). Returns the detached EdgeSet too, and with
        ``anchor`` (a frozen copy of the correspondence predictor) its confidences (E,2) on the
        same edges, else None. The edge cache is dropped: the predictor's weights are about to
        change."""
        self.edge_cache = EdgeCache()
        target, conf, anchor_conf = self._predict_with_grad(patches, edge_patch, edge_dst,
                                                            init_uv, anchor, conf_head_only)
        conf = conf.clamp(CONF_EPS, 1 - CONF_EPS)
        if anchor_conf is not None:
            anchor_conf = anchor_conf.clamp(CONF_EPS, 1 - CONF_EPS)
        edges = EdgeSet(patches, edge_patch, edge_dst, init_uv,
                        target.detach().to(init_uv.dtype), conf.detach().to(init_uv.dtype))
        return edges, target, conf, anchor_conf

    def predict_jittered(self, patches: PatchSet, edge_patch: torch.Tensor,
                         edge_dst: torch.Tensor, init_uv: torch.Tensor, offsets: torch.Tensor
                         ) -> torch.Tensor:
        """Targets (E,2, full-resolution px, with gradients into the predictor) of every edge
        predicted from ``init_uv + offsets``: the start-jitter replay of online learning."""
        return self._predict_with_grad(patches, edge_patch, edge_dst,
                                       init_uv + offsets.to(init_uv.dtype))[0]

    def _predict_with_grad(self, patches: PatchSet, edge_patch: torch.Tensor,
                           edge_dst: torch.Tensor, start_uv: torch.Tensor,
                           anchor: torch.nn.Module | None = None,
                           conf_head_only: bool = False
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One network call from ``start_uv`` (full-resolution px) with gradients into the
        predictor: targets (E,2, full-resolution px) and unclamped confidences (E,2); and the
        unclamped confidences of ``anchor`` on the same correlation (None without it). With
        ``conf_head_only`` the confidences' gradients reach the confidence layer alone."""
        pf, dst, rank = self._slots(patches, edge_dst)
        s = self._scale()
        patches, edge_patch, coords = self._inputs(patches, edge_patch, start_uv)
        with torch.no_grad():  # nothing before the predictor learns: computed once, no graph
            feats = self.store.features()
            gmap, ctx, _ = self._patch_features(patches, pf, s, feats)
            corr = self.net.edge_correlation(feats, gmap, edge_patch, dst, coords)
            ctx = ctx[edge_patch]
            frames = self.net.edge_frames(pf, edge_patch, dst, rank)
            anchor_conf = None if anchor is None else anchor(corr, ctx, edge_patch, *frames)[1]
        with torch.enable_grad():
            delta, conf = self.net.update(corr, ctx, edge_patch, *frames, conf_head_only)
        # back to the host (differentiable: the gradients return to the device)
        host = start_uv.device
        return (((coords + delta) / s).to(host), conf.to(host),
                None if anchor_conf is None else anchor_conf.to(host))
