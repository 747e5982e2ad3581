"""A narrower correspondence predictor taught by the shipped one (speed: ``docs/speed.md``).

The predictor's message passing runs on every edge of every frame and its cost grows with the
square of its width (``update_dim``). The *teacher* (a trained front end) tracks synthetic
training sequences in the VIO; every ``every``-th network call is recorded: the correlation rows
and context vectors of its edges, the edge graph, and the teacher's flow deltas and confidences.
A *student* with a smaller width learns to give the same outputs on the same graphs. The frozen
image encoders are copied unchanged, so the correlations, the patches and the ONNX encoder are
the teacher's.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from avio.errors import ConfigError
from avio.learning.frontend_net import FrameFeatures, FrontendNet


@dataclass
class RecordedCall:
    """One network call of the teacher: inputs (float16 to halve the memory) and outputs."""

    corr: torch.Tensor  # (E, corr_dim) float16
    context: torch.Tensor  # (P, context_dim) float16, one row per patch
    edge_patch: torch.Tensor  # (E,) int64
    src: torch.Tensor  # (E,) int64: time rank of the patch's frame
    dst: torch.Tensor  # (E,) int64: time rank of the target frame
    delta: torch.Tensor  # (E, 2) float32, feature px
    conf: torch.Tensor  # (E, 2) float32, in (0, 1)

    @property
    def edges(self) -> int:
        return int(self.edge_patch.numel())


class CallRecorder:
    """Stands in for ``net.predict`` (same arguments and outputs) and keeps every ``every``-th
    call with at least ``min_edges`` edges.

    Tracking mostly asks for edges whose start is already within a fraction of a pixel, so each
    kept call is recorded a second time with every start moved by a random offset (per edge a
    Gaussian of standard deviation uniform in [0, ``jitter_px``] feature px): the student also
    learns the teacher's larger corrections. What tracking gets is the unmoved call's output:
    the teacher's, or with ``student`` given, the student's (the states the student's own
    tracking visits, labelled by the teacher: a DAgger round). Both share the encoders, so the
    correlation is computed once."""

    def __init__(self, net: FrontendNet, every: int = 4, min_edges: int = 64,
                 jitter_px: float = 1.5, seed: int = 0,
                 student: FrontendNet | None = None) -> None:
        if every < 1:
            raise ConfigError(f"every must be >= 1, got {every}")
        self.net, self.every, self.min_edges = net, int(every), int(min_edges)
        self.student = student
        self.jitter_px = float(jitter_px)
        self.gen = torch.Generator().manual_seed(seed)
        self.calls: list[RecordedCall] = []
        self.seen = 0

    def _run(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
             edge_patch: torch.Tensor, edge_dst: torch.Tensor, coords: torch.Tensor,
             src: torch.Tensor, dst: torch.Tensor, keep: bool, returned: bool = True
             ) -> tuple[torch.Tensor, torch.Tensor]:
        corr = self.net.edge_correlation(feats, gmap, edge_patch, edge_dst, coords)
        delta, conf = self.net.update(corr, ctx[edge_patch], edge_patch, src, dst)
        if keep:
            self.calls.append(RecordedCall(corr.half(), ctx.half(), edge_patch.clone(),
                                           src.clone(), dst.clone(), delta.float().clone(),
                                           conf.float().clone()))
        if self.student is not None and returned:
            return self.student.update(corr, ctx[edge_patch], edge_patch, src, dst)
        return delta, conf

    def __call__(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
                 patch_frame: torch.Tensor, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                 coords: torch.Tensor, frame_rank: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        src, dst = self.net.edge_frames(patch_frame, edge_patch, edge_dst, frame_rank)
        keep = self.seen % self.every == 0 and edge_patch.numel() >= self.min_edges
        self.seen += 1
        out = self._run(feats, gmap, ctx, edge_patch, edge_dst, coords, src, dst, keep)
        if keep and self.jitter_px > 0:
            n = coords.shape[0]
            sigma = torch.rand(n, 1, generator=self.gen) * self.jitter_px
            moved = coords + sigma * torch.randn(n, 2, generator=self.gen)
            self._run(feats, gmap, ctx, edge_patch, edge_dst, moved, src, dst, True, False)
        return out


def make_student(teacher: FrontendNet, update_dim: int, seed: int = 0) -> FrontendNet:
    """A front end with the teacher's encoders (copied) and a fresh predictor ``update_dim``
    wide."""
    if update_dim < 8:
        raise ConfigError(f"update_dim must be >= 8, got {update_dim}")
    with torch.random.fork_rng():  # the caller's random state is left as it was
        torch.manual_seed(seed)
        student = FrontendNet(dataclasses.replace(teacher.config, update_dim=int(update_dim)))
    student.fnet.load_state_dict(teacher.fnet.state_dict())
    student.inet.load_state_dict(teacher.inet.state_dict())
    return student


@dataclass(frozen=True)
class DistillConfig:
    """Training of the student's predictor on recorded calls."""

    steps: int = 6000
    lr: float = 2e-3
    warmup_steps: int = 200
    weight_decay: float = 1e-4
    conf_weight: float = 0.5  # weight of the confidence-logit term against the delta term
    # delta errors weighted by the teacher's confidence to this power (the solver weighs each
    # residual by confidence^3; 0: every edge alike)
    delta_conf_power: float = 0.0
    grad_clip: float = 5.0
    seed: int = 0


def distill_terms(student: FrontendNet, call: RecordedCall, conf_power: float = 0.0
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean |delta_s - delta_t| (feature px; weighted by the teacher's confidence to
    ``conf_power``) and mean |logit c_s - logit c_t| on one call.

    The confidences are matched as logits: the solver uses them cubed, so a difference near 1
    matters as much as one near 0.5."""
    delta, conf = student.update(call.corr.float(), call.context.float()[call.edge_patch],
                                 call.edge_patch, call.src, call.dst)
    eps = 1e-4
    if conf_power:
        w = call.conf ** conf_power
        d_err = ((delta - call.delta).abs() * w).sum() / w.sum()
    else:
        d_err = (delta - call.delta).abs().mean()
    c_err = (torch.logit(conf.clamp(eps, 1 - eps))
             - torch.logit(call.conf.clamp(eps, 1 - eps))).abs().mean()
    return d_err, c_err


def _lr_factor(step: int, cfg: DistillConfig) -> float:
    """Linear warm-up, then cosine decay to 2 % of the peak."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def evaluate(student: FrontendNet, calls: list[RecordedCall]) -> dict:
    """Edge-weighted means of the loss terms over ``calls`` (no gradients)."""
    tot: dict[str, float] = {}
    n = 0
    with torch.no_grad():
        for call in calls:
            d_err, c_err = distill_terms(student, call)
            for k, v in (("delta_l1", d_err), ("conf_logit_l1", c_err)):
                tot[k] = tot.get(k, 0.0) + float(v) * call.edges
            n += call.edges
    return {k: v / max(n, 1) for k, v in tot.items()}


def train_student(student: FrontendNet, calls: list[RecordedCall], cfg: DistillConfig,
                  state: dict | None = None,
                  on_step: Callable[[int, dict, dict], None] | None = None) -> dict:
    """Fit ``student.update`` to ``calls`` for ``cfg.steps`` steps (one call a step, shuffled).

    ``state`` (from an earlier return value) resumes the optimiser and the step count;
    ``on_step(step, metrics, state)`` is called after each step (progress, checkpoints). Returns
    the state: ``step``, ``optimizer``, ``wall_s``, and the last metrics."""
    if not calls:
        raise ConfigError("no recorded calls to distil from")
    params = list(student.update.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, wall = 0, 0.0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        step, wall = int(state["step"]), float(state["wall_s"])
    student.update.train()
    metrics: dict = {}

    def order_of(epoch: int) -> torch.Tensor:  # a function of the epoch: resumes exactly
        return torch.randperm(len(calls),
                              generator=torch.Generator().manual_seed(cfg.seed * 100_003 + epoch))

    order = order_of(step // len(calls))
    while step < cfg.steps:
        t0 = time.perf_counter()
        if step % len(calls) == 0:
            order = order_of(step // len(calls))
        call = calls[int(order[step % len(calls)])]
        for g in opt.param_groups:
            g["lr"] = cfg.lr * _lr_factor(step, cfg)
        d_err, c_err = distill_terms(student, call, cfg.delta_conf_power)
        loss = d_err + cfg.conf_weight * c_err
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = float(torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip))
        if math.isfinite(gnorm):
            opt.step()
        step += 1
        wall += time.perf_counter() - t0
        metrics = {"delta_l1": float(d_err.detach()), "conf_logit_l1": float(c_err.detach()),
                   "loss": float(loss.detach()), "grad_norm": gnorm,
                   "lr": opt.param_groups[0]["lr"]}
        state = {"step": step, "optimizer": opt.state_dict(), "wall_s": wall,
                 "metrics": metrics}
        if on_step is not None:
            on_step(step, metrics, state)
    student.update.eval()
    return state if state is not None else {"step": step, "wall_s": wall, "metrics": metrics}
