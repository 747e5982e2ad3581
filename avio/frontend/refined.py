"""The learned front end followed by the learned photometric refiner
(:class:`avio.learning.refiner.PhotometricRefiner`): the network's patches and confidences,
its targets moved towards their full-resolution Lucas-Kanade refinement by a learned weight.
Online learning adapts the refiner alone (``visual_params: refiner``), through the same
differentiable path as the network's own targets."""

from __future__ import annotations

import numpy as np
import torch

from avio.frontend.edges import EdgeSet, Frontend, PatchSet, TargetWrapper
from avio.learning.gate import local_contrast
from avio.learning.refiner import PhotometricRefiner

REUSE_PX = 0.2  # an edge whose network target moved less keeps its last LK refinement


class RefinedFrontend(TargetWrapper):
    """``inner`` (a learned front end) with ``refiner`` after it; :attr:`alpha_mean` logs the
    mean blend weight of every call."""

    def __init__(self, inner: Frontend, refiner: PhotometricRefiner) -> None:
        super().__init__(inner, "refined")
        self.refiner = refiner
        self.images: dict[int, np.ndarray] = {}
        self.alpha_mean: list[float] = []
        # (source frame, target frame, patch pixel x16) -> (network target, LK refinement,
        # features, usable) of the edge's last refinement; ``reused`` of ``edges`` came from it
        self._cache: dict[tuple[int, ...], tuple] = {}
        self.reused = self.edges = 0

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.inner.add_frame(frame_id, image)
        self.images[int(frame_id)] = (local_contrast(image) if self.refiner.normalise
                                      else np.ascontiguousarray(image))

    def remove_frame(self, frame_id: int) -> None:
        self.inner.remove_frame(frame_id)
        fid = int(frame_id)
        self.images.pop(fid, None)
        for key in [k for k in self._cache if k[0] == fid or k[1] == fid]:
            del self._cache[key]

    def _lk(self, es: EdgeSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The refiner's LK refinements, features and usable flags of every edge; an edge whose
        network target moved less than ``REUSE_PX`` since its last refinement keeps that one
        (LK from nearly the same start converges to the same point), as the network's own edge
        cache does, so that LK runs only on what changed."""
        src, dst = es.edge_src.numpy(), es.edge_dst.numpy()
        uv0 = es.patches.uv[es.edge_patch].numpy()
        target = es.target_uv.detach().double().numpy()
        conf = es.confidence.detach().double().numpy()
        n = len(target)
        keys = list(zip(src.tolist(), dst.tolist(), *np.rint(uv0 * 16).astype(np.int64).T.tolist(),
                        strict=True))
        refined, feats, ok = np.empty((n, 2)), np.zeros((n, 4)), np.zeros(n, bool)
        miss = []
        for k, key in enumerate(keys):
            c = self._cache.get(key)
            if c is not None and np.abs(c[0] - target[k]).max() < REUSE_PX:
                refined[k], feats[k], ok[k] = c[1], c[2], c[3]
            else:
                miss.append(k)
        self.reused += n - len(miss)
        self.edges += n
        if miss:
            m = np.asarray(miss)
            r, f, o = self.refiner.features(self.images, src[m], dst[m], uv0[m], target[m],
                                            conf[m])
            refined[m], feats[m], ok[m] = r, f, o
            for j, k in enumerate(miss):
                self._cache[keys[k]] = (target[k].copy(), r[j], f[j], bool(o[j]))
        feats[:, 3] = np.where(ok, conf.mean(-1), 0.0)  # the current confidence
        return refined, feats, ok

    def _refine(self, es: EdgeSet) -> torch.Tensor:
        """The refined targets (E,2), with gradients into the refiner when grad is enabled."""
        target = es.target_uv.detach().double()
        refined, feats, ok = (torch.from_numpy(a) for a in self._lk(es))
        feats = feats.float()
        out = self.refiner(target, refined, feats, ok)
        with torch.no_grad():
            self.alpha_mean.append(float(self.refiner.alpha(feats, ok).mean()))
        return out

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        with torch.no_grad():
            return self._refine(es)

    def predict_differentiable(self, patches: PatchSet, edge_patch: torch.Tensor,
                               edge_dst: torch.Tensor, init_uv: torch.Tensor,
                               anchor: torch.nn.Module | None = None,
                               conf_head_only: bool = False
                               ) -> tuple[EdgeSet, torch.Tensor, torch.Tensor, None]:
        """As ``LearnedFrontend.predict_differentiable``, with gradients into the refiner only
        (the network predicts without a graph: it does not learn here). ``anchor`` and
        ``conf_head_only`` concern the network and are not used."""
        es = self.inner.predict(patches, edge_patch, edge_dst, init_uv)
        if len(es) == 0:
            return es, es.target_uv, es.confidence, None
        with torch.enable_grad():
            target = self._refine(es)
        edges = EdgeSet(es.patches, es.edge_patch, es.edge_dst, es.init_uv,
                        target.detach().to(es.target_uv.dtype), es.confidence)
        return edges, target, es.confidence, None
