"""Supervised pre-training of the front end on synthetic clips (DPVO recipe, scaled down).

One training example is a clip with ground-truth depth and body poses. Patches are sampled per
frame (gradient-biased and random), every patch is linked to every other frame of the clip, and
the state (poses of frames >= ``n_fixed``, inverse depths) is perturbed. Then ``n_updates`` unrolled
steps: reproject with the current state, predict flow delta + confidence, and (if ``use_ba``)
run two visual-only Gauss-Newton iterations (``avio.backend.torch_ba.visual_gauss_newton``).
Losses: end-point error of the predicted targets and, with BA, of the reprojections through the
refined state, a pose loss, and a confidence calibration term (BCE against exp(-|error|/2px)).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from avio.backend.torch_ba import visual_gauss_newton
from avio.config_io import config_to_dict, portable_path
from avio.devices import module_device, resolve_device, to_device
from avio.errors import SamplingError, WeightsError, require
from avio.geometry import so3
from avio.geometry.projection import reproject_with_depth
from avio.learning.checkpoint import (
    export_weights,
    load_checkpoint,
    load_frontend,
    next_phase_name,
    phase_lineage,
    read_metadata,
    save_checkpoint,
)
from avio.learning.correspondence import calibration_bce
from avio.learning.edge_problem import TrainSettings, build_problem
from avio.learning.encoder import STRIDE, normalize_image
from avio.learning.flow_data import Clip, ClipDataset, find_sequences
from avio.learning.frontend_net import PRESETS, FrontendNet, preset
from avio.learning.patchify import gradient_score


def pose_error(R: torch.Tensor, t: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor,
               max_rot: float = torch.inf, max_trans: float = torch.inf
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean rotation angle (rad) and translation error (m) of frames >= 1 relative to frame 0.

    Per-frame errors are clamped at ``max_rot`` / ``max_trans`` (a robust loss: one diverged
    solve must not dominate the gradient).
    """
    dR = R[0].T @ R[1:]
    dR_gt = R_gt[0].T @ R_gt[1:]
    ang = so3.log(dR_gt.transpose(-1, -2) @ dR).norm(dim=-1)
    dt = (R[0].T @ (t[1:] - t[0])[..., None])[..., 0]
    dt_gt = (R_gt[0].T @ (t_gt[1:] - t_gt[0])[..., None])[..., 0]
    return ang.clamp(max=max_rot).mean(), (dt - dt_gt).norm(dim=-1).clamp(max=max_trans).mean()


class PretrainObjective(nn.Module):
    """Wraps the network so that one ``forward(clip)`` returns the loss (DDP-friendly)."""

    def __init__(self, net: FrontendNet, settings: TrainSettings) -> None:
        super().__init__()
        self.net, self.settings = net, settings

    def forward(self, clip: Clip, gen: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss of one clip (mean over the unrolled updates) and scalar metrics for logging.

        Raises SamplingError when the clip has fewer than 8 usable edges and FloatingPointError on
        a non-finite loss; the training loop then draws another clip.
        """
        st, net = self.settings, self.net
        # the clip's problem is drawn on the host (the CPU generator: the same draws on every
        # device), then the clip and the problem move to where the network is
        host, clip = clip, to_device(clip, module_device(net))
        n_frames, h, w = clip.images.shape
        feats = net.encode(clip.images)
        with torch.no_grad():
            score = gradient_score(normalize_image(host.images))
        pb = to_device(build_problem(host, score, net.config.patches_per_frame, st, gen),
                       clip.images.device)
        gmap, ctx = net.patch_features(feats, pb.patch_frame, pb.centers)
        K, T_bc = clip.intrinsics, clip.T_bc
        src = pb.patch_frame[pb.edge_patch]
        R, t, d = pb.R0, pb.t0, pb.d0
        init_uv, front, _ = reproject_with_depth(R, t, T_bc, K, pb.patch_uv[pb.edge_patch],
                                                 d[pb.edge_patch], src, pb.edge_dst)
        init_epe = (init_uv - pb.gt_uv).norm(dim=-1)
        mask = pb.gt_valid & front & (init_epe < st.max_init_epe_px)
        if int(mask.sum()) < 8:
            raise SamplingError("fewer than 8 usable edges in this clip")
        mf = mask.float()
        with torch.no_grad():
            rot0, tr0 = pose_error(R, t, clip.R_wb, clip.t_wb)
        total = clip.images.new_zeros((), dtype=torch.float32)
        metrics: dict[str, float] = {}
        coords = (init_uv / STRIDE).detach()
        target = init_uv
        for it in range(st.n_updates):
            if it > 0 and st.use_ba:  # reproject through the refined state
                uv, _, _ = reproject_with_depth(R, t, T_bc, K, pb.patch_uv[pb.edge_patch],
                                                d[pb.edge_patch], src, pb.edge_dst)
                coords = (uv / STRIDE).detach()
            elif it > 0:  # no solver: the next call starts at the previous targets
                coords = (target / STRIDE).detach()
            delta, conf = net.predict(feats, gmap, ctx, pb.patch_frame, pb.edge_patch,
                                      pb.edge_dst, coords)
            target = (coords + delta) * STRIDE
            err = target - pb.gt_uv
            epe = err.norm(dim=-1)
            # clamped: an edge driven far off by a diverged solve must not dominate the loss
            loss_flow = (epe.clamp(max=st.loss_clamp_px) * mf).sum() / mf.sum()
            loss_conf = calibration_bce(conf, err, 2.0, mf)
            loss = loss_flow + st.conf_weight * loss_conf
            if st.use_ba:
                wgt = conf * mf[:, None]
                R, t, d = visual_gauss_newton(R, t, d, pb.patch_uv, pb.patch_frame,
                                              pb.edge_patch, pb.edge_dst, target, wgt, K, T_bc,
                                              n_fixed=st.n_fixed, iters=st.ba_iters,
                                              image_size=(float(w), float(h)))
                d = d.clamp(1e-3, 10.0)
                uv_ba, _, _ = reproject_with_depth(R, t, T_bc, K, pb.patch_uv[pb.edge_patch],
                                                   d[pb.edge_patch], src, pb.edge_dst)
                epe_ba = (uv_ba - pb.gt_uv).norm(dim=-1).clamp(max=st.loss_clamp_px)
                loss_ba = (epe_ba * mf).sum() / mf.sum()
                rot_e, tr_e = pose_error(R, t, clip.R_wb, clip.t_wb, st.loss_clamp_rad,
                                         st.loss_clamp_m)
                loss = loss + loss_ba + st.pose_weight * (rot_e + tr_e)
                metrics["epe_ba"] = float(loss_ba.detach())
                metrics["rot_err_deg"] = float(rot_e.detach()) * 180 / torch.pi
                metrics["trans_err_m"] = float(tr_e.detach())
                R, t, d = R.detach(), t.detach(), d.detach()
            if not torch.isfinite(loss):
                raise FloatingPointError("non-finite loss")
            total = total + loss / st.n_updates
            if it == 0:
                metrics["epe_pred_first"] = float(loss_flow.detach())
        sel = mask
        metrics.update(
            loss=float(total.detach()), epe_init=float(init_epe[sel].mean()),
            epe_pred=float(loss_flow.detach()), conf_loss=float(loss_conf.detach()),
            within_1px=float((epe[sel] < 1.0).float().mean()), edges=float(sel.sum()),
            rot_err_init_deg=float(rot0) * 180 / torch.pi, trans_err_init_m=float(tr0))
        return total, metrics


# --------------------------------------------------------------------------- training loop


@dataclass(frozen=True)
class PretrainConfig:
    """Everything one pre-training run needs; stored in checkpoints and the model card."""

    data: tuple[str, ...]
    out: str
    preset: str = "cpu"
    steps: int = 2000
    lr: float = 4e-4
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    clip_len: int = 5
    crop: tuple[int, int] | None = (320, 192)
    scale: tuple[float, float] | None = None  # (probability, smallest factor) of shrinking a clip
    max_stride: int = 2
    seed: int = 0
    checkpoint_every: int = 50
    log_every: int = 1
    max_minutes: float | None = None
    export: str | None = None
    resume: bool = True
    init_weights: str | None = None  # start from these weights (fresh optimiser and schedule)
    phase_name: str | None = None  # this run's name in the weights' ``phases`` lineage
    threads: int | None = None  # torch CPU threads per process (None: leave torch's setting)
    settings: TrainSettings = TrainSettings()

    def __post_init__(self) -> None:
        require(len(self.data) > 0, "data must list at least one folder")
        require(self.preset in PRESETS,
               f"preset must be one of {', '.join(map(repr, PRESETS))}, got {self.preset!r}")
        for name in ("steps", "max_stride", "checkpoint_every", "log_every"):
            require(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        require(self.clip_len >= 2, f"clip_len must be >= 2, got {self.clip_len}")
        require(self.lr > 0, f"lr must be > 0, got {self.lr}")
        for name in ("weight_decay", "grad_clip"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        require(self.crop is None or min(self.crop) >= 16,
               f"crop must be at least 16 x 16 pixels (or null), got {self.crop}")
        require(self.scale is None or (0 <= self.scale[0] <= 1 and 0 < self.scale[1] <= 1),
               f"scale must be (probability in [0, 1], smallest factor in (0, 1]), "
               f"got {self.scale}")
        require(self.max_minutes is None or self.max_minutes > 0,
               f"max_minutes must be > 0 (or null), got {self.max_minutes}")
        require(self.threads is None or self.threads >= 1,
               f"threads must be >= 1 (or null), got {self.threads}")


def _distributed() -> tuple[int, int]:
    """(rank, world size); initialises the gloo process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def run_pretraining(cfg: PretrainConfig, device: str = "cpu") -> dict[str, float]:
    """Train (or resume) on ``device`` and return the final running-mean metrics; rank 0
    writes all files (checkpoints and weights load on any device)."""
    rank, world = _distributed()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    # what the weights' metadata records: JSON of the config, no machine's absolute paths
    train_config = config_to_dict(cfg, outside="name")
    out = Path(cfg.out)
    sequences = [s for d in cfg.data for s in find_sequences(d)]
    ds = ClipDataset(sequences, cfg.clip_len, size=10**9, seed=cfg.seed,
                     max_stride=cfg.max_stride, crop=cfg.crop, augment=True,
                     scale=cfg.scale)
    net = FrontendNet(preset(cfg.preset)).to(resolve_device(device))
    objective = PretrainObjective(net, cfg.settings)
    model: nn.Module = DistributedDataParallel(objective) if world > 1 else objective
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps + 1,
                                                pct_start=0.05, cycle_momentum=False,
                                                anneal_strategy="linear")
    step, wall, skipped = 0, 0.0, 0
    stopped_by: str | None = None
    ckpt_path = out / "checkpoint.pt"
    init_meta = read_metadata(cfg.init_weights) if cfg.init_weights else None
    phase_name = cfg.phase_name or next_phase_name(init_meta)
    if cfg.resume and ckpt_path.is_file():
        state = load_checkpoint(ckpt_path)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, wall = int(state["step"]), float(state["wall_seconds"])
    elif cfg.init_weights:
        init = load_frontend(cfg.init_weights)
        if init.config != net.config:
            raise WeightsError(cfg.init_weights,
                               f"preset {init.config.name!r} != {cfg.preset!r}")
        net.load_state_dict(init.state_dict())
    writer = SummaryWriter(str(out / "tb")) if rank == 0 else None
    running: dict[str, float] = {}
    history: list[dict[str, float]] = []

    def mean_recent() -> dict[str, float]:
        recent = history[-100:]
        keys = set().union(*recent) if recent else set()
        return {k: sum(h[k] for h in recent if k in h) / sum(k in h for h in recent)
                for k in sorted(keys)}

    def write_state(final: bool) -> None:
        if rank != 0:
            return
        save_checkpoint(ckpt_path, {"model": net.state_dict(), "optimizer": opt.state_dict(),
                                    "scheduler": sched.state_dict(), "step": step,
                                    "wall_seconds": wall, "config": train_config})
        info = {"steps": step, "planned_steps": cfg.steps, "wall_seconds": round(wall, 1),
                "world_size": world, "final": final, "recent_metrics": mean_recent(),
                "data": [portable_path(s.root, outside="name") for s in sequences],
                "use_ba": cfg.settings.use_ba, "init_weights": train_config["init_weights"],
                "train_config": train_config}
        if stopped_by is not None:
            info["stopped_by"] = stopped_by
        info.update(phase_lineage(info, phase_name, init_meta))
        export_weights(net, out / "frontend_latest.safetensors", info)
        if cfg.export:
            export_weights(net, cfg.export, info)
        (out / "progress.json").write_text(json.dumps(info, indent=1, default=str) + "\n")

    bar = tqdm(total=cfg.steps, initial=step, disable=rank != 0, desc="pretrain",
               dynamic_ncols=True)
    t_start = time.time() - wall
    net.train()
    while step < cfg.steps:
        if cfg.max_minutes is not None and (time.time() - t_start) > 60 * cfg.max_minutes:
            stopped_by = f"max_minutes ({cfg.max_minutes:g}) at step {step} of {cfg.steps} planned"
            break
        t0 = time.time()
        for attempt in range(8):  # every rank must step: retry clips without usable edges
            idx = (step * world + rank) * 8 + attempt
            gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + idx)
            try:
                loss, metrics = model(ds[idx], gen)
                break
            except (SamplingError, FloatingPointError):
                continue
        else:
            raise RuntimeError("8 clips in a row without usable edges or finite loss")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        if torch.isfinite(gnorm):  # same on every rank: gradients are all-reduced
            opt.step()
        else:
            skipped += 1
        sched.step()
        step += 1
        metrics["skipped_steps"] = float(skipped)
        wall = time.time() - t_start
        metrics["grad_norm"] = float(gnorm)
        metrics["lr"] = sched.get_last_lr()[0]
        metrics["step_seconds"] = time.time() - t0
        history.append(metrics)
        for k, v in metrics.items():
            running[k] = v if k not in running else 0.95 * running[k] + 0.05 * v
        if writer is not None and step % cfg.log_every == 0:
            for k, v in metrics.items():
                writer.add_scalar(f"train/{k}", v, step)
        bar.update(1)
        bar.set_postfix(epe0=f"{running['epe_init']:.2f}", epe=f"{running['epe_pred']:.2f}",
                        loss=f"{running['loss']:.2f}")
        if step % cfg.checkpoint_every == 0:
            write_state(final=False)
    write_state(final=step >= cfg.steps)
    bar.close()
    if writer is not None:
        writer.close()
    return mean_recent()
