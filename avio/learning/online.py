"""Online continual learning of the two predictors while tracking (paper Sec. 3.2, 4.2).

One iteration = one tracked frame. The tracker hands the learner the differentiable solution of
its window (the torch replica of the back end's two Gauss-Newton iterations, run from the same
start on the predictions that carry gradients) and the learner builds the paper's feedback
losses: the photometric loss (Eq. 13-14) into the correspondence predictor, and the IMU loss
(Eq. 15-18, the *predicted* bias, unit weights) into the bias GRU. The encoder stays frozen.

Gradients of the visual loss are accumulated and stepped every ``visual_every`` frames; the
bias network steps every ``imu_every`` frames. A non-finite or exploding loss or gradient skips
the step; ``rollback_after`` bad steps in a row restore the last good weights and optimiser
state (counted). :meth:`OnlineLearner.start` / :meth:`OnlineLearner.stop` switch the modules at
any frame without touching the tracking.
"""

from __future__ import annotations

import copy
import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from avio.data.types import ImuNoise
from avio.devices import module_device
from avio.errors import ConfigError
from avio.geometry.projection import reproject
from avio.imu.preintegration import preintegrate
from avio.imu.residuals import imu_loss
from avio.learning.bias_net import BiasNet
from avio.learning.correspondence import calibration_bce
from avio.learning.gate import local_contrast
from avio.learning.photometric import (
    grey_image,
    huber,
    match_photometric_loss,
    photometric_loss,
)
from avio.learning.replay import ReplayBuffer
from avio.learning.teacher import SmoothingTeacher

log = logging.getLogger(__name__)

MODULES = ("visual", "imu")
VISUAL_LOSSES = ("ba", "match", "both", "none")
VISUAL_PARAMS = ("all", "delta_head", "conf_head", "refiner")
ANCHOR_MODES = ("edge", "quantile")
ANCHOR_REACHES = ("all", "head")
MATCH_WEIGHTINGS = ("none", "solver")
TEACHERS = ("none", "smoother")


@dataclass(frozen=True)
class LearningConfig:
    """The schedule and safety limits of online learning (defaults: the paper's, Sec. 4.1)."""

    visual_every: int = 100  # frames of accumulated photometric gradient per predictor step
    visual_lr: float = 1e-5
    imu_every: int = 1  # frames per bias-network step
    imu_lr: float = 1e-4  # while the BA does not use the learned bias yet (first epochs)
    imu_lr_trusted: float = 1e-6  # once VIBA uses it
    # fraction of the epochs before VIBA trusts the learned bias (the paper's 30 of 60 epochs;
    # before, the BA runs the random-walk model and only the GRU learns from its states)
    trust_bias_after: float = 0.5
    # what the visual loss scores: "ba" the reprojection through the optimised states (the
    # paper's Eq. 13-14, through the two GN iterations), "match" the predicted targets
    # themselves, "both" their sum (docs/online_learning.md compares them), "none" neither
    # (only the start-jitter replay and the confidence target, when on, learn)
    visual_loss: str = "ba"
    photometric_radius: int = 1  # patch (2r+1)^2 pixels
    photometric_zero_mean: bool = True
    image_blur_sigma: float = 1.0  # px, images blurred before the photometric loss
    # the photometric losses on contrast-normalised images (avio.learning.gate.local_contrast,
    # not in the paper): a lighting or exposure change between frames does not count as error
    photometric_contrast: bool = False
    # Start-jitter replay (not in the paper): with > 0, every learning frame also predicts all
    # edges from starts moved by Gaussian noise of this sigma (full-resolution px, clipped at
    # 3 sigma) and adds the match loss of those targets. Tracking with the IMU hands the
    # predictor starts within a pixel or two, so learning only there teaches it to forget the
    # larger corrections that bootstrapping and visual-only tracking need
    # (docs/online_learning.md, "Start-jitter replay").
    start_jitter_px: float = 0.0
    # which of the correspondence predictor's weights the visual loss updates: "all",
    # "delta_head" (the last flow layer only: the confidences, which the solver's weights come
    # from, stay exactly the pre-trained ones) or "conf_head" (the last confidence layer only:
    # the matches stay the pre-trained ones, the solver's weights of them learn) or "refiner"
    # (the network stays the pre-trained one; the learned photometric refiner after it,
    # avio.learning.refiner, adapts: the predictor handed to the learner is the refiner)
    visual_params: str = "all"
    # L2-SP (not in the paper; 0 = off): each step's gradient gets this weight times
    # (theta - theta_0), the pull of the squared distance to the weights learning began with
    # (the pre-trained ones), so that online steps cannot wander far from what pre-training
    # taught. One weight per module: the refiner has 5 parameters, the bias GRU thousands.
    l2sp_visual: float = 0.0
    l2sp_imu: float = 0.0
    # Confidence anchor (not in the paper; 0 = off): this weight times the mean squared change
    # of the predictor's confidences against the weights learning began with, on the same
    # edges. The solver's weights come from the confidences, and the match loss does not
    # score them (docs/online_learning.md, "Confidence anchor").
    confidence_anchor: float = 0.0
    # "edge": each edge's confidence is held to the anchor's; "quantile": only their
    # distribution (sorted values) is, so the ranking of the edges may change
    confidence_anchor_mode: str = "edge"
    # where the anchor's gradient goes: "all" the whole predictor; "head" the confidence
    # layer alone, so that the match loss moves the shared layers freely and the confidence
    # layer re-learns the pre-trained confidences on their new features
    confidence_anchor_reach: str = "all"
    # the match loss's mean over the edges: "none" plain, "solver" weighted by the solver's
    # weights of the edges (confidence ** power x robust weight, as constants), so that the
    # matches the solver trusts count and its outliers do not
    match_weighting: str = "none"
    # Self-supervised confidence calibration (not in the paper; 0 = off): this weight times
    # the pre-training's calibration term, the BCE of each confidence against
    # exp(-|residual| / confidence_target_px) per axis, where the residual is the match's
    # distance to its reprojection through the optimised states (constants) instead of to
    # the ground truth. Edges the solution does not explain keep low confidences
    # (docs/online_learning.md, "What limits the remedies", 3).
    confidence_target: float = 0.0
    confidence_target_px: float = 2.0
    # A teacher with more information than the window (not in the paper; "none" = off):
    # "smoother", the previous pass solved whole (avio.learning.teacher). Its targets enter the
    # visual loss as teacher_weight x the Huber distance (teacher_huber_px) of each predicted
    # match to the smoothed reprojection, and the IMU loss scores the smoothed states.
    teacher: str = "none"
    teacher_weight: float = 1.0
    teacher_huber_px: float = 1.0
    # Replay of pre-training clips (not in the paper; 0 = off): every learning step adds this
    # weight times the ground-truth loss of a minibatch (replay_batch) of the project's own
    # rendered pre-training data (avio.learning.replay): exact targets for the refiner, the
    # true bias for the bias GRU. The refiner and the bias GRU only.
    replay_weight: float = 0.0
    replay_batch: int = 256
    max_grad_norm: float = 1.0  # gradient clipping of each step
    explode_factor: float = 20.0  # a loss above this x the running median is skipped
    rollback_after: int = 5  # consecutive bad steps before the weights roll back

    def __post_init__(self) -> None:
        if self.visual_every < 1 or self.imu_every < 1 or self.rollback_after < 1:
            raise ConfigError("visual_every, imu_every and rollback_after must be >= 1")
        for name in ("visual_lr", "imu_lr", "imu_lr_trusted", "max_grad_norm",
                     "explode_factor", "confidence_target_px", "teacher_huber_px"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.trust_bias_after <= 1:
            raise ConfigError(f"trust_bias_after must lie in [0, 1], got {self.trust_bias_after}")
        for name, allowed in (("visual_params", VISUAL_PARAMS),
                              ("match_weighting", MATCH_WEIGHTINGS),
                              ("confidence_anchor_reach", ANCHOR_REACHES),
                              ("confidence_anchor_mode", ANCHOR_MODES),
                              ("visual_loss", VISUAL_LOSSES),
                              ("teacher", TEACHERS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got "
                                  f"{getattr(self, name)!r}")
        if self.visual_loss == "none" and not (self.start_jitter_px > 0
                                                or self.confidence_target > 0):
            raise ConfigError("visual_loss none needs start_jitter_px or confidence_target > 0 "
                              "(otherwise the visual predictor has nothing to learn from)")
        if self.visual_params == "refiner" and (self.start_jitter_px > 0
                                                or self.confidence_anchor > 0
                                                or self.confidence_target > 0):
            raise ConfigError("visual_params refiner learns the refiner alone: start_jitter_px, "
                              "confidence_anchor and confidence_target concern the network and "
                              "must be 0")
        if not (self.l2sp_visual >= 0 and self.l2sp_imu >= 0 and self.teacher_weight >= 0
                and self.replay_weight >= 0 and self.replay_batch >= 1):
            raise ConfigError("l2sp_visual, l2sp_imu, teacher_weight and replay_weight must be "
                              ">= 0, replay_batch >= 1")
        if self.replay_weight > 0 and self.visual_params not in ("refiner",):
            raise ConfigError("replay serves the refiner and the bias GRU: it needs "
                              "visual_params refiner")
        if self.photometric_radius < 0 or self.image_blur_sigma < 0 or \
                not self.start_jitter_px >= 0 or not self.confidence_anchor >= 0 or \
                not self.confidence_target >= 0:
            raise ConfigError("photometric_radius, image_blur_sigma, start_jitter_px, "
                              "confidence_anchor and confidence_target must be >= 0")


# The paper's schedule, and one that learns within a few CPU epochs (docs/online_learning.md).
PRESETS = {
    "paper": LearningConfig(),
    "cpu": LearningConfig(visual_every=1, visual_lr=3e-1, visual_loss="both", imu_lr=1e-4,
                          photometric_contrast=True, photometric_radius=2,
                          imu_lr_trusted=1e-5, visual_params="refiner", l2sp_visual=1e-3,
                          l2sp_imu=1e-3),
}


def learning_preset(name: str) -> LearningConfig:
    """The named schedule (``paper`` or ``cpu``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown learning preset {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]


@dataclass
class LearningStats:
    """Counters and loss sums since the last :meth:`reset` (one epoch)."""

    visual_losses: list[float] = field(default_factory=list)
    imu_losses: list[float] = field(default_factory=list)
    visual_steps: int = 0
    imu_steps: int = 0
    skipped: int = 0
    rollbacks: int = 0

    def summary(self) -> dict:
        """Mean losses and counts (NaN means when nothing was learned)."""
        mean = lambda x: float(np.mean(x)) if x else float("nan")  # noqa: E731
        return {"visual_loss": mean(self.visual_losses), "imu_loss": mean(self.imu_losses),
                "visual_steps": self.visual_steps, "imu_steps": self.imu_steps,
                "skipped_steps": self.skipped, "rollbacks": self.rollbacks}


class _GuardedOptimizer:
    """Adam on one module with the safety rules: skip bad losses and gradients, roll back to
    the last good state after ``rollback_after`` bad steps in a row."""

    def __init__(self, name: str, module: nn.Module, lr: float, cfg: LearningConfig,
                 stats: LearningStats, l2sp: float = 0.0) -> None:
        self.name, self.module, self.cfg, self.stats = name, module, cfg, stats
        self.params = [p for p in module.parameters() if p.requires_grad]
        self.l2sp = l2sp
        self.origin = [p.detach().clone() for p in self.params]  # theta_0 of L2-SP
        self.opt = torch.optim.Adam(self.params, lr=lr)
        self.recent: deque[float] = deque(maxlen=50)
        self.bad = 0
        self.pending = 0  # backward passes accumulated since the last step
        self.frames = 0  # losses accepted, the clock of ``every``
        self._good = self._snapshot()

    def set_lr(self, lr: float) -> None:
        for group in self.opt.param_groups:
            group["lr"] = lr

    def _snapshot(self) -> tuple[dict, dict]:
        return (copy.deepcopy(self.module.state_dict()), copy.deepcopy(self.opt.state_dict()))

    def _reject(self, why: str) -> None:
        self.opt.zero_grad(set_to_none=True)
        self.pending = 0
        self.stats.skipped += 1
        self.bad += 1
        log.warning("%s learning step skipped: %s", self.name, why)
        if self.bad >= self.cfg.rollback_after:
            self.module.load_state_dict(self._good[0])
            self.opt.load_state_dict(self._good[1])
            self.stats.rollbacks += 1
            self.bad = 0
            log.warning("%s weights rolled back to the last good state", self.name)

    def accumulate(self, loss: torch.Tensor) -> bool:
        """Back-propagate ``loss`` unless it is non-finite or exploding; False if refused."""
        value = float(loss.detach())
        med = float(np.median(self.recent)) if len(self.recent) >= 10 else None
        if not math.isfinite(value):
            self._reject(f"non-finite loss {value}")
            return False
        self.recent.append(value)  # refused ones too: a lasting new level becomes the norm
        if med is not None and value > self.cfg.explode_factor * max(med, 1e-12):
            self._reject(f"loss {value:.3g} exploded (median {med:.3g})")
            return False
        loss.backward()
        self.pending += 1
        return True

    def learn(self, loss: torch.Tensor, every: int, losses: list[float]) -> float | None:
        """Accumulate ``loss`` (its value appended to ``losses``) and step every ``every``
        accepted losses; returns its value, or None if it was refused."""
        if not self.accumulate(loss):
            return None
        value = float(loss.detach())
        losses.append(value)
        self.frames += 1
        if self.frames % every == 0 and self.step():
            if self.name == "visual":
                self.stats.visual_steps += 1
            else:
                self.stats.imu_steps += 1
        return value

    def step(self) -> bool:
        """One optimiser step on the accumulated gradient (averaged); False if refused."""
        if self.pending == 0:
            return False
        grads = [p.grad for p in self.params if p.grad is not None]
        if not grads:
            self.pending = 0
            return False
        if self.pending > 1:
            for g in grads:
                g.div_(self.pending)
        if not all(bool(torch.isfinite(g).all()) for g in grads):
            self._reject("non-finite gradient")
            return False
        if self.l2sp > 0:
            for p, p0 in zip(self.params, self.origin, strict=True):
                if p.grad is not None:
                    p.grad.add_(p.detach() - p0, alpha=self.l2sp)
        torch.nn.utils.clip_grad_norm_(self.params, self.cfg.max_grad_norm)
        self.opt.step()
        self.opt.zero_grad(set_to_none=True)
        self.pending = 0
        if not all(bool(torch.isfinite(p).all()) for p in self.params):
            self._reject("non-finite weights after the step")
            return False
        self.bad = 0
        self._good = self._snapshot()
        return True

    def state_dict(self) -> dict:
        return {"module": self.module.state_dict(), "optimizer": self.opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.module.load_state_dict(state["module"])
        self.opt.load_state_dict(state["optimizer"])
        self._good = self._snapshot()


def calibration_loss(confidence: torch.Tensor, target_uv: torch.Tensor, R_wb: torch.Tensor,
                     t_wb: torch.Tensor, inv_depth: torch.Tensor, patch_uv: torch.Tensor,
                     patch_frame: torch.Tensor, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                     intrinsics: torch.Tensor, T_bc: torch.Tensor, scale_px: float
                     ) -> tuple[torch.Tensor, int]:
    """The pre-training's calibration term (:func:`calibration_bce`) with the optimised
    solution standing in for the ground truth: r, each target's (E,2) residual to its
    reprojection through the states (all constants here), over the edges in front of their
    target camera; and how many those are."""
    dt = R_wb.dtype
    with torch.no_grad():
        uv, front = reproject(R_wb.detach(), t_wb.detach(), T_bc.to(dt), intrinsics.to(dt),
                              patch_uv[edge_patch].to(dt),
                              inv_depth.detach()[edge_patch].clamp_min(1e-6),
                              patch_frame[edge_patch], edge_dst)
        ok = front & torch.isfinite(uv).all(-1)
    if not bool(ok.any()):
        return confidence.sum() * 0.0, 0
    residual = target_uv.detach().to(dt)[ok] - uv[ok]
    return calibration_bce(confidence[ok].to(dt), residual, scale_px), int(ok.sum())


def _visual_trainable(predictor: nn.Module, cfg: LearningConfig) -> nn.Module:
    """The part of the predictor the visual loss updates (``visual_params``); with a head
    (``delta_head``, ``conf_head``) the rest is frozen (requires_grad off), so no gradient is
    computed for it. With ``refiner`` the predictor handed over is the refiner: all of it."""
    if cfg.visual_params in ("all", "refiner"):
        return predictor
    name = cfg.visual_params.removesuffix("_head")
    head = getattr(predictor, name, None)
    if not isinstance(head, nn.Module):
        raise ConfigError(f"visual_params {cfg.visual_params!r} needs a predictor with a "
                          f".{name} head")
    for p in predictor.parameters():
        p.requires_grad_(False)
    for p in head.parameters():
        p.requires_grad_(True)
    return head


class OnlineLearner:
    """Holds the learnable predictors, their optimisers and the frames' images; the tracker
    calls :meth:`visual_feedback` and :meth:`imu_feedback` once per tracked frame.

    Its tensors follow the modules it trains (:func:`avio.devices.module_device`): the images
    and the visual loss where the predictor lives, the IMU loss where the bias GRU does; the
    feedback takes tensors from anywhere and moves them (differentiably)."""

    def __init__(self, predictor: nn.Module | None, bias_net: BiasNet | None,
                 imu_noise: ImuNoise | None = None, config: LearningConfig | None = None,
                 seed: int = 0) -> None:
        self.cfg = config or LearningConfig()
        self.stats = LearningStats()
        self.imu_noise = imu_noise or ImuNoise()
        self.predictor = predictor
        self.bias_net = bias_net
        self.device = module_device(predictor)  # the images and the visual loss
        self.visual = (None if predictor is None else
                       _GuardedOptimizer("visual", _visual_trainable(predictor, self.cfg),
                                         self.cfg.visual_lr, self.cfg, self.stats,
                                         self.cfg.l2sp_visual))
        self.imu = (None if bias_net is None else
                    _GuardedOptimizer("imu", bias_net, self.cfg.imu_lr, self.cfg, self.stats,
                                      self.cfg.l2sp_imu))
        # the predictor as this learner got it, frozen: what the confidence anchor holds to
        self.anchor = (None if predictor is None or self.cfg.confidence_anchor <= 0 else
                       copy.deepcopy(predictor).requires_grad_(False))
        self.modules: set[str] = set()
        self.modules_ever: set[str] = set()  # every module started at some point
        self.images: dict[int, torch.Tensor] = {}
        self.generator = torch.Generator().manual_seed(seed)
        # the smoothed previous pass (teacher: smoother); None until one is handed over
        self.teacher: SmoothingTeacher | None = None
        # pre-training clips with their ground truth (replay_weight > 0); None: no replay
        self.replay: ReplayBuffer | None = None

    # ------------------------------------------------------------------ switching
    def start(self, modules: tuple[str, ...] | list[str] = MODULES) -> None:
        """Learn ``modules`` (``visual``, ``imu``) from the next frame on."""
        unknown = set(modules) - set(MODULES)
        if unknown:
            raise ConfigError(f"unknown learning modules {sorted(unknown)}; choose from "
                              f"{list(MODULES)}")
        if "visual" in modules and self.visual is None:
            raise ConfigError("visual learning needs the learned front end")
        if "imu" in modules and self.imu is None:
            raise ConfigError("IMU learning needs a bias network")
        self.modules = set(modules)
        self.modules_ever |= self.modules

    def stop(self) -> None:
        """Stop learning (pending accumulated gradients are stepped first)."""
        if self.visual is not None and self.visual.step():
            self.stats.visual_steps += 1
        self.modules = set()

    def learns(self, module: str) -> bool:
        return module in self.modules

    def set_imu_lr(self, lr: float) -> None:
        if self.imu is not None:
            self.imu.set_lr(lr)

    # ------------------------------------------------------------------ images
    def add_image(self, frame_id: int, image_u8: np.ndarray) -> None:
        """Keep the frame's (blurred) intensities for the photometric loss."""
        if self.cfg.photometric_contrast:
            image_u8 = local_contrast(image_u8)
        self.images[int(frame_id)] = grey_image(image_u8, self.cfg.image_blur_sigma).to(
            self.device)

    def keep_images(self, frame_ids: list[int]) -> None:
        """Forget the images of frames that left the window."""
        live = set(frame_ids)
        for fid in [f for f in self.images if f not in live]:
            del self.images[fid]

    # ------------------------------------------------------------------ feedback
    def start_offsets(self, n: int, dtype: torch.dtype = torch.float64) -> torch.Tensor | None:
        """Offsets (n,2), full-resolution px, of the start-jitter replay; None when it is off."""
        sigma = self.cfg.start_jitter_px
        if sigma <= 0:
            return None
        noise = torch.randn((n, 2), generator=self.generator, dtype=torch.float64)
        return (noise.clamp(-3.0, 3.0) * sigma).to(dtype)

    def visual_feedback(self, frame_ids: list[int], R_wb: torch.Tensor, t_wb: torch.Tensor,
                        inv_depth: torch.Tensor, patch_uv: torch.Tensor,
                        patch_frame: torch.Tensor, edge_patch: torch.Tensor,
                        edge_dst: torch.Tensor, intrinsics: torch.Tensor, T_bc: torch.Tensor,
                        target_uv: torch.Tensor | None = None,
                        jittered_uv: torch.Tensor | None = None,
                        confidence_drift: torch.Tensor | None = None,
                        solver_weight: torch.Tensor | None = None,
                        confidence: torch.Tensor | None = None) -> float | None:
        """The visual loss of the differentiable window solution (frames in window order,
        ``patch_frame`` / ``edge_dst`` local) and / or of the predicted ``target_uv`` (E,2),
        as ``visual_loss`` says, plus the match loss of ``jittered_uv`` (E,2: the same edges
        predicted from jittered starts, see ``start_jitter_px``) and ``confidence_anchor``
        times ``confidence_drift``; accumulates its gradient, steps when due.
        ``solver_weight`` (E,2): the solver's weights of the edges (``match_weighting``);
        ``confidence`` (E,2, with gradients): the confidences ``confidence_target`` scores."""
        if not self.learns("visual") or any(f not in self.images for f in frame_ids):
            return None
        here = lambda t: None if t is None else t.to(self.device)  # noqa: E731
        (R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst, intrinsics, T_bc,
         target_uv, jittered_uv, confidence_drift, solver_weight, confidence) = map(here, (
            R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst, intrinsics,
            T_bc, target_uv, jittered_uv, confidence_drift, solver_weight, confidence))
        images = torch.stack([self.images[f] for f in frame_ids])
        r, zm = self.cfg.photometric_radius, self.cfg.photometric_zero_mean
        terms = []
        if self.cfg.visual_loss in ("ba", "both"):
            terms.append(photometric_loss(images, R_wb, t_wb, inv_depth, patch_uv, patch_frame,
                                          edge_patch, edge_dst, intrinsics, T_bc, r, zm))
        if self.cfg.visual_loss in ("match", "both") and target_uv is not None:
            w = (solver_weight.detach().mean(-1) if self.cfg.match_weighting == "solver"
                 and solver_weight is not None else None)
            terms.append(match_photometric_loss(images, patch_uv[edge_patch],
                                                patch_frame[edge_patch], target_uv, edge_dst,
                                                r, zm, w))
        if jittered_uv is not None:
            terms.append(match_photometric_loss(images, patch_uv[edge_patch],
                                                patch_frame[edge_patch], jittered_uv, edge_dst,
                                                r, zm))
        if self.teacher is not None and self.cfg.teacher_weight > 0 and target_uv is not None:
            loss, n = self.teacher_loss(frame_ids, inv_depth, patch_uv, patch_frame,
                                        edge_patch, edge_dst, target_uv)
            terms.append((self.cfg.teacher_weight * loss, n))
        if self.cfg.confidence_target > 0 and confidence is not None and target_uv is not None:
            loss, n = calibration_loss(confidence, target_uv, R_wb, t_wb, inv_depth, patch_uv,
                                       patch_frame, edge_patch, edge_dst, intrinsics, T_bc,
                                       self.cfg.confidence_target_px)
            terms.append((self.cfg.confidence_target * loss, n))
        if self.replay is not None and self.cfg.replay_weight > 0:
            loss = self.replay.refiner_loss(self.predictor)
            if loss is not None:
                terms.append((self.cfg.replay_weight * loss, 1))
        terms = [loss for loss, n in terms if n > 0 and loss.requires_grad]
        if not terms:
            return None
        if confidence_drift is not None and self.anchor is not None:
            terms.append(self.cfg.confidence_anchor * confidence_drift)
        return self.visual.learn(sum(terms), self.cfg.visual_every, self.stats.visual_losses)

    def teacher_loss(self, frame_ids: list[int], inv_depth: torch.Tensor,
                     patch_uv: torch.Tensor, patch_frame: torch.Tensor,
                     edge_patch: torch.Tensor, edge_dst: torch.Tensor, target_uv: torch.Tensor
                     ) -> tuple[torch.Tensor, int]:
        """Mean Huber distance (``teacher_huber_px``) of the predicted matches ``target_uv``
        (E,2, with gradients) to the teacher's targets, over the edges it gives; and how
        many those are."""
        ids = np.asarray(frame_ids, dtype=np.int64)
        host = lambda t: t.detach().cpu().numpy()  # noqa: E731
        uv, ok = self.teacher.targets(ids[host(patch_frame)], host(patch_uv), host(inv_depth),
                                      host(edge_patch), ids[host(edge_dst)], host(target_uv))
        uv, ok = uv.to(target_uv), ok.to(target_uv.device)
        if not bool(ok.any()):
            return target_uv.sum() * 0.0, 0
        dist = (target_uv[ok] - uv[ok]).norm(dim=-1)
        return huber(dist, self.cfg.teacher_huber_px).mean(), int(ok.sum())

    def confidence_drift(self, conf: torch.Tensor, anchor_conf: torch.Tensor) -> torch.Tensor:
        """Mean squared change of the confidences ``conf`` (E,2, with gradients) against the
        :attr:`anchor`'s on the same edges: the term ``confidence_anchor`` weighs. With
        ``confidence_anchor_mode: quantile`` both are sorted first, per axis: the
        distribution of the confidences is held, which edge gets which is free."""
        anchor_conf = anchor_conf.to(conf.dtype)
        if self.cfg.confidence_anchor_mode == "quantile":
            conf, anchor_conf = conf.sort(0).values, anchor_conf.sort(0).values
        return ((conf - anchor_conf) ** 2).mean()

    def predict_bias(self, acc: torch.Tensor, gyro: torch.Tensor, mask: torch.Tensor,
                     prev_ba: torch.Tensor, prev_bg: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """The bias network's prediction with gradients (float32 inputs)."""
        f = torch.float32
        return self.bias_net(acc.to(f), gyro.to(f), mask, prev_ba.to(f), prev_bg.to(f))

    def imu_feedback(self, acc: np.ndarray, gyro: np.ndarray, dt: np.ndarray, mask: np.ndarray,
                     prev_ba: np.ndarray, prev_bg: np.ndarray,
                     states: tuple[np.ndarray, ...], noise: ImuNoise | None = None,
                     frame_ids: list[int] | None = None) -> float | None:
        """IMU loss (Eq. 15-18) of intervals (B, N, 3) between optimised states
        ``(R_i, p_i, v_i, R_j, p_j, v_j)``; the bias is re-predicted with gradients from the
        previous VIBA biases ``prev_*`` (B, 3). ``noise``: the IMU's (default: the learner's).
        With a teacher and the intervals' ``frame_ids`` (B+1), the smoothed states replace
        those the teacher has. Steps every ``imu_every`` frames."""
        if not self.learns("imu") or acc.shape[0] == 0:
            return None
        if self.teacher is not None and frame_ids is not None:
            smoothed, ok = self.teacher.interval_states(frame_ids)
            states = tuple(np.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)
                           for a, b in zip(states, smoothed, strict=True))
        dev = module_device(self.bias_net)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
        m = torch.as_tensor(np.asarray(mask), dtype=torch.bool, device=dev)
        ba, bg = self.predict_bias(t(acc), t(gyro), m, t(prev_ba), t(prev_bg))
        noise = noise or self.imu_noise
        pre = preintegrate(t(acc), t(gyro), t(dt), ba, bg, noise, mask=m)
        loss = imu_loss(*(t(s) for s in states), pre, noise.gravity_vector)
        if self.replay is not None and self.cfg.replay_weight > 0:
            extra = self.replay.bias_loss(self.bias_net)
            if extra is not None:
                loss = loss + self.cfg.replay_weight * extra
        return self.imu.learn(loss, self.cfg.imu_every, self.stats.imu_losses)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        """Both predictors and their optimisers (for checkpoints)."""
        return {"visual": None if self.visual is None else self.visual.state_dict(),
                "imu": None if self.imu is None else self.imu.state_dict(),
                "frames": tuple(0 if o is None else o.frames for o in (self.visual, self.imu))}

    def load_state_dict(self, state: dict) -> None:
        for name, opt in (("visual", self.visual), ("imu", self.imu)):
            if opt is not None and state.get(name) is not None:
                opt.load_state_dict(state[name])
        for opt, frames in zip((self.visual, self.imu), state.get("frames", (0, 0)),
                               strict=True):
            if opt is not None:
                opt.frames = frames

    def reset_stats(self) -> LearningStats:
        """Start a new epoch's counters; returns the finished epoch's."""
        done, self.stats = self.stats, LearningStats()
        for opt in (self.visual, self.imu):
            if opt is not None:
                opt.stats = self.stats
        return done
