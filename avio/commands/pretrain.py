"""Pre-train the visual front end on synthetic sequences; ``torchrun`` runs it data-parallel.

avio-pretrain --config configs/pretrain/phase9.yaml           # one shipped phase, as it ran
avio-pretrain --config configs/pretrain/phase9.yaml --steps 10 --out runs/try   # flags win
avio-pretrain --data data/synth_train --out runs/pretrain --steps 2000 \\
    --export runs/pretrain.safetensors
torchrun --nproc_per_node 2 scripts/pretrain.py --config ...   (gloo, CPU)
avio-pretrain --config ... --device cuda   (one process; built, not yet run on a GPU)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from avio.cli import (
    add_config_args,
    add_device_arg,
    emit_json,
    parse_config,
    parse_given,
    print_config,
    run_main,
)
from avio.config_io import load_config
from avio.learning.edge_problem import Perturbation, TrainSettings
from avio.learning.pretrain import PretrainConfig, run_pretraining

# option dest -> config key (dotted for nested fields); options not listed are not config
_KEYS = {
    "data": "data", "out": "out", "preset": "preset", "steps": "steps", "lr": "lr",
    "clip_len": "clip_len", "crop": "crop", "scale_aug": "scale", "max_stride": "max_stride",
    "updates": "settings.n_updates", "ba": "settings.use_ba",
    "ba_fixed_frames": "settings.n_fixed", "rot_deg": "settings.perturbation.rot_deg",
    "trans_m": "settings.perturbation.trans_m",
    "log_inv_depth": "settings.perturbation.log_inv_depth", "seed": "seed",
    "checkpoint_every": "checkpoint_every", "max_minutes": "max_minutes", "export": "export",
    "init_weights": "init_weights", "phase_name": "phase_name", "threads": "threads",
}
_DEFAULT_THREADS = 1


def build_parser() -> argparse.ArgumentParser:
    """Every option; defaults shown are :class:`PretrainConfig`'s."""
    d, s, pt = PretrainConfig, TrainSettings, Perturbation
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_config_args(p)
    p.add_argument("--data", nargs="+", help="folders of ASL sequences (required without --config)")
    p.add_argument("--out", help="run folder: checkpoint, TensorBoard logs (required without "
                                 "--config)")
    p.add_argument("--json", metavar="PATH", help="also write the final metrics here")
    p.add_argument("--preset", default=d.preset, choices=["cpu", "paper"])
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--lr", type=float, default=d.lr, help="peak of the one-cycle schedule")
    p.add_argument("--clip-len", type=int, default=d.clip_len)
    p.add_argument("--crop", type=int, nargs=2, default=list(d.crop), metavar=("W", "H"))
    p.add_argument("--no-crop", action="store_true")
    p.add_argument("--scale-aug", type=float, nargs=2, default=None, metavar=("P", "S_MIN"),
                   help="shrink a clip with probability P by a factor in [S_MIN, 1] (INTER_AREA, "
                        "as the front end shrinks large frames)")
    p.add_argument("--max-stride", type=int, default=d.max_stride)
    p.add_argument("--updates", type=int, default=s.n_updates, help="unrolled updates per clip")
    p.add_argument("--ba", choices=["on", "off"], default="on",
                   help="two visual Gauss-Newton iterations after each update (pose loss)")
    p.add_argument("--ba-fixed-frames", type=int, default=s.n_fixed,
                   help="leading frames kept exact and fixed in the solver (gauge + scale)")
    p.add_argument("--rot-deg", type=float, default=pt.rot_deg)
    p.add_argument("--trans-m", type=float, default=pt.trans_m)
    p.add_argument("--log-inv-depth", type=float, default=pt.log_inv_depth)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and export) after this")
    p.add_argument("--export", default=None, help="also write the weights here (safetensors)")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--init-weights", default=None,
                   help="start from these safetensors weights (new optimiser and schedule)")
    p.add_argument("--phase-name", default=None,
                   help="this run's name in the exported file's phases (default phase<N>)")
    p.add_argument("--threads", type=int, default=_DEFAULT_THREADS,
                   help="torch CPU threads per process")
    add_device_arg(p, "the training")
    return p


def config_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, given: set[str]
                     ) -> PretrainConfig:
    """The run's config: ``--config``'s file, then the options given on the command line."""
    if a.config is None and not {"data", "out"} <= given:
        p.error("--data and --out are required without --config")
    if a.no_crop and "crop" in given:
        p.error("--crop and --no-crop exclude each other")
    values = {"crop": a.crop, "scale_aug": a.scale_aug, "ba": a.ba == "on"}
    over = {key: values.get(dest, getattr(a, dest)) for dest, key in _KEYS.items()
            if dest in given}
    if a.no_crop:
        over["crop"] = None
    if a.no_resume:
        over["resume"] = False
    cfg = load_config(a.config, PretrainConfig, over)
    return cfg if cfg.threads is not None else dataclasses.replace(cfg, threads=_DEFAULT_THREADS)


def parse_args(argv: list[str] | None = None) -> PretrainConfig:
    """The :class:`PretrainConfig` of a command line."""
    p = build_parser()
    a, given = parse_given(p, argv)
    return config_from_args(p, a, given)


def main(argv: list[str] | None = None) -> int:
    cfg, a = parse_config(build_parser(), argv, config_from_args)
    if a.print_config:
        return print_config(cfg)
    from avio.devices import resolve_device

    resolve_device(a.device)  # before any data is read: no CUDA, one error line
    metrics = run_pretraining(cfg, a.device)
    emit_json(metrics, a.json, indent=1)
    return 0


def cli() -> None:
    """Console entry point ``avio-pretrain``."""
    sys.exit(run_main(main))
