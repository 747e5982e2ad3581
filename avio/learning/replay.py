"""Replay of pre-training data beside the online steps (continual learning's rehearsal).

Online learning sees only the sequence at hand; a small buffer of the project's own rendered
pre-training clips, with their ground-truth losses, is stepped beside the self-supervised loss,
so that what pre-training taught keeps being taught. Two kinds of samples, one per learner:

- refiner: edges of a frozen pass over a clip, each with the network's target, its
  Lucas-Kanade refinement and features (what ``RefinedFrontend`` computes; collected by
  ``avio.frontend.replay_samples``) and the exact target from the clip's depth; the loss is the
  Huber distance of the refined target to the exact one.
- bias GRU: the raw IMU between consecutive frames with the ground-truth bias before and after;
  the loss is the prediction's error in units of the bias prior's sigmas.

The clips are rendered once into the cache (``avio.data.default_sequence.cache_dir``) with the
pre-training's textures and knobs (``scripts/make_pretrain_data.sh``, seeds 100 and 101).
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from avio.data.default_sequence import cache_dir
from avio.data.sequence import Sequence
from avio.data.types import ImuSamples
from avio.devices import module_device
from avio.errors import ConfigError
from avio.imu.preintegration import intervals_from_samples
from avio.learning.bias_net import BiasNet
from avio.learning.photometric import huber
from avio.learning.refiner import PhotometricRefiner

log = logging.getLogger(__name__)

# the first two training sequences of scripts/make_pretrain_data.sh, shorter
TRAIN_TEXTURES = ("camera,astronaut,grass,gravel,coffee,rocket,text,moon,page,coins,"
                  "hubble_deep_field,immunohistochemistry")
CLIPS = (
    {"name": "euroc_like_room_s100", "seed": 100, "scene": "room", "light_level": 0.5,
     "light_change": 0.0, "aggressiveness": 0.8, "blur_sigma": 0.0},
    {"name": "euroc_like_hall_s101", "seed": 101, "scene": "hall", "light_level": 0.8,
     "light_change": 0.3, "aggressiveness": 1.0, "blur_sigma": 0.5},
)
CLIP_SECONDS = 6.0
CLIP_SIZE = (376, 240)


def ensure_replay_clips(progress: bool = False) -> list[Path]:
    """The replay clips, rendered into ``cache_dir()/replay`` unless complete copies exist
    (each rendered into a temporary sibling and renamed when complete)."""
    from avio.data.synthetic import generate_sequence

    paths = []
    for clip in CLIPS:
        knobs = {k: v for k, v in clip.items() if k not in ("name", "seed")}
        path = cache_dir() / "replay" / f"{clip['name']}_{CLIP_SECONDS:g}s"
        if not (path / "mav0" / "synthetic.yaml").is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + f".tmp{os.getpid()}")
            shutil.rmtree(tmp, ignore_errors=True)
            try:
                generate_sequence(tmp, preset="euroc_like", seconds=CLIP_SECONDS,
                                  seed=int(clip["seed"]), progress=progress, width=CLIP_SIZE[0],
                                  height=CLIP_SIZE[1], texture_set=TRAIN_TEXTURES, **knobs)
                shutil.rmtree(path, ignore_errors=True)
                os.replace(tmp, path)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        paths.append(path)
    return paths


@dataclass
class RefinerSamples:
    """Edges for the refiner's replay: network target, LK refinement, features, usable, and
    the exact target, all (N, ...)."""

    target: torch.Tensor  # (N,2) float64
    refined: torch.Tensor  # (N,2) float64
    feats: torch.Tensor  # (N,4) float32
    ok: torch.Tensor  # (N,) bool
    true: torch.Tensor  # (N,2) float64

    def __len__(self) -> int:
        return int(self.target.shape[0])

    def subset(self, index: np.ndarray | torch.Tensor) -> RefinerSamples:
        """The samples at ``index``."""
        return RefinerSamples(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def cat(parts: list[RefinerSamples]) -> RefinerSamples:
        return RefinerSamples(*(torch.cat([getattr(p, f.name) for p in parts])
                                for f in fields(RefinerSamples)))


@dataclass
class BiasSamples:
    """Frame intervals for the bias GRU's replay: padded raw IMU (N, M, 3), its mask (N, M),
    and the ground-truth bias at the start (``prev_*``) and the end (``true_*``), (N, 3)."""

    acc: torch.Tensor
    gyro: torch.Tensor
    mask: torch.Tensor
    prev_ba: torch.Tensor
    prev_bg: torch.Tensor
    true_ba: torch.Tensor
    true_bg: torch.Tensor

    def __len__(self) -> int:
        return int(self.acc.shape[0])


def bias_samples(seq: Sequence) -> BiasSamples:
    """The bias GRU's replay intervals of ``seq`` (ground truth with bias columns): the IMU
    between every pair of consecutive frames."""
    gt, imu = seq.groundtruth, seq.imu
    if gt is None or not gt.has_biases:
        raise ConfigError(f"{seq.path}: bias replay needs a ground truth with bias columns")
    times = np.asarray(seq.frame_times_ns, dtype=np.int64)
    times = times[(times >= imu.t_ns[0]) & (times <= imu.t_ns[-1])]
    cuts, prev, true = [], [], []
    for a, b in zip(times[:-1], times[1:], strict=True):
        sel = (imu.t_ns >= a) & (imu.t_ns <= b)
        if int(sel.sum()) < 2:
            continue
        cuts.append(ImuSamples(imu.t_ns[sel], imu.gyro[sel], imu.acc[sel]))
        prev.append(np.searchsorted(gt.t_ns, a).clip(0, len(gt) - 1))
        true.append(np.searchsorted(gt.t_ns, b).clip(0, len(gt) - 1))
    if not cuts:
        raise ConfigError(f"{seq.path}: no IMU between its frames for the bias replay")
    acc, gyro, _, mask = intervals_from_samples(cuts, dtype=torch.float32)
    f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    return BiasSamples(acc, gyro, mask, f(gt.ba[prev]), f(gt.bg[prev]), f(gt.ba[true]),
                       f(gt.bg[true]))


class ReplayBuffer:
    """Minibatches of replay samples and their ground-truth losses (see the module)."""

    def __init__(self, refiner: RefinerSamples | None, bias: BiasSamples | None,
                 batch: int = 256, seed: int = 0, sigma_acc: float = 0.1,
                 sigma_gyro: float = 0.01, huber_px: float = 1.0) -> None:
        if batch < 1:
            raise ConfigError("the replay batch must be >= 1")
        self.refiner, self.bias, self.batch = refiner, bias, batch
        self.sigma_acc, self.sigma_gyro, self.huber_px = sigma_acc, sigma_gyro, huber_px
        self.generator = torch.Generator().manual_seed(seed)

    def _pick(self, n: int) -> torch.Tensor:
        return torch.randint(0, n, (min(self.batch, n),), generator=self.generator)

    def refiner_loss(self, refiner: PhotometricRefiner) -> torch.Tensor | None:
        """Mean Huber distance of a minibatch's refined targets to the exact ones."""
        s = self.refiner
        if s is None or len(s) == 0:
            return None
        i, dev = self._pick(len(s)), module_device(refiner)
        b = lambda x: x[i].to(dev)  # noqa: E731 - the minibatch where the module is
        out = refiner(b(s.target), b(s.refined), b(s.feats), b(s.ok))
        return huber((out - b(s.true)).norm(dim=-1), self.huber_px).mean()

    def bias_loss(self, bias_net: BiasNet) -> torch.Tensor | None:
        """Mean squared error of a minibatch's predicted biases, in prior sigmas."""
        s = self.bias
        if s is None or len(s) == 0:
            return None
        i, dev = self._pick(len(s)), module_device(bias_net)
        b = lambda x: x[i].to(dev)  # noqa: E731 - the minibatch where the module is
        ba, bg = bias_net(b(s.acc), b(s.gyro), b(s.mask), b(s.prev_ba), b(s.prev_bg))
        return ((((ba - b(s.true_ba)) / self.sigma_acc) ** 2).sum(-1)
                + (((bg - b(s.true_bg)) / self.sigma_gyro) ** 2).sum(-1)).mean()
