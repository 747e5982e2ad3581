"""The refiner's replay samples of a pre-training clip: a frozen pass that keeps, of every
front-end call, the refiner's inputs and the exact target of each usable edge
(``avio.learning.replay`` steps them beside the online loss)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from avio.data.sequence import Sequence
from avio.errors import ConfigError
from avio.frontend.edges import EdgeSet, Frontend
from avio.frontend.oracle import OracleFrontend
from avio.frontend.refined import RefinedFrontend
from avio.learning.refiner import PhotometricRefiner
from avio.learning.replay import RefinerSamples


class _Collecting(RefinedFrontend):
    """A learned front end that tracks with the network's own targets and keeps, of every
    call, the refiner's inputs and the exact target of each usable edge."""

    def __init__(self, inner: Frontend, refiner: PhotometricRefiner, seq: Sequence,
                 max_error_px: float) -> None:
        super().__init__(inner, refiner)
        self.oracle = OracleFrontend(seq)
        self.max_error_px = max_error_px
        self.parts: list[RefinerSamples] = []

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        super().add_frame(frame_id, image)
        self.oracle.add_frame(frame_id, image)

    def remove_frame(self, frame_id: int) -> None:
        super().remove_frame(frame_id)
        self.oracle.remove_frame(frame_id)

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        refined, feats, ok = self._lk(es)
        true = self.oracle.predict(es.patches, es.edge_patch, es.edge_dst,
                                   es.init_uv).target_uv.double()
        target = es.target_uv.detach().double()
        # an exact target far from the network's is an occlusion, not a lesson for the refiner
        keep = torch.from_numpy(ok) & torch.isfinite(true).all(-1) & (
            (true - target).abs().max(-1).values < self.max_error_px)
        if bool(keep.any()):
            self.parts.append(RefinerSamples(target[keep], torch.from_numpy(refined)[keep],
                                             torch.from_numpy(feats).float()[keep],
                                             torch.ones(int(keep.sum()), dtype=torch.bool),
                                             true[keep]))
        return es.target_uv


def refiner_samples(seq: Sequence, track: Callable[[Callable], object],
                    refiner: PhotometricRefiner,
                    max_error_px: float = 4.0) -> RefinerSamples:
    """The refiner's replay edges of ``seq`` (with depth): ``track(wrap_frontend)`` runs one
    frozen pass with the front end wrapped as given (``avio.vio.adaptive.track_once``)."""
    box: list[_Collecting] = []

    def wrap(fe: Frontend) -> Frontend:
        box.append(_Collecting(fe, refiner, seq, max_error_px))
        return box[-1]

    track(wrap)
    if not box or not box[0].parts:
        raise ConfigError(f"{seq.path}: the replay pass gave no usable edge")
    return RefinerSamples.cat(box[0].parts)
