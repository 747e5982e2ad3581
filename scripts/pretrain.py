"""Pre-train the visual front end on synthetic sequences; ``torchrun`` runs it data-parallel.

python scripts/pretrain.py --data /work/synth_train --out runs/pretrain --steps 2000 \
    --export avio/weights/frontend_cpu.safetensors
torchrun --nproc_per_node 2 scripts/pretrain.py ...   (gloo, CPU)
"""

from __future__ import annotations

import argparse
import json
import sys

import _bootstrap  # noqa: F401
import torch

from avio.learning.pretrain import Perturbation, PretrainConfig, TrainSettings, run_pretraining


def parse_args(argv: list[str] | None = None) -> PretrainConfig:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", nargs="+", required=True, help="folders of ASL sequences")
    p.add_argument("--out", required=True, help="run folder (checkpoint, TensorBoard logs)")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--clip-len", type=int, default=5)
    p.add_argument("--crop", type=int, nargs=2, default=[320, 192], metavar=("W", "H"))
    p.add_argument("--no-crop", action="store_true")
    p.add_argument("--scale-aug", type=float, nargs=2, default=None, metavar=("P", "S_MIN"),
                   help="shrink a clip with probability P by a factor in [S_MIN, 1] (INTER_AREA, "
                        "as the front end shrinks large frames)")
    p.add_argument("--max-stride", type=int, default=2)
    p.add_argument("--updates", type=int, default=3, help="unrolled updates per clip")
    p.add_argument("--ba", choices=["on", "off"], default="on",
                   help="two visual Gauss-Newton iterations after each update (pose loss)")
    p.add_argument("--ba-fixed-frames", type=int, default=2,
                   help="leading frames kept exact and fixed in the solver (gauge + scale)")
    p.add_argument("--rot-deg", type=float, default=1.5)
    p.add_argument("--trans-m", type=float, default=0.08)
    p.add_argument("--log-inv-depth", type=float, default=0.3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint-every", type=int, default=50)
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and export) after this")
    p.add_argument("--export", default=None, help="also write the weights here (safetensors)")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--init-weights", default=None,
                   help="start from these safetensors weights (new optimiser and schedule)")
    p.add_argument("--phase-name", default=None,
                   help="this run's name in the exported file's phases (default phase<N>)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    settings = TrainSettings(n_updates=a.updates, use_ba=a.ba == "on", n_fixed=a.ba_fixed_frames,
                             perturbation=Perturbation(a.rot_deg, a.trans_m, a.log_inv_depth))
    return PretrainConfig(data=tuple(a.data), out=a.out, preset=a.preset, steps=a.steps,
                          lr=a.lr, clip_len=a.clip_len,
                          crop=None if a.no_crop else (a.crop[0], a.crop[1]),
                          scale=None if a.scale_aug is None else (a.scale_aug[0], a.scale_aug[1]),
                          max_stride=a.max_stride, seed=a.seed,
                          checkpoint_every=a.checkpoint_every, max_minutes=a.max_minutes,
                          export=a.export, resume=not a.no_resume,
                          init_weights=a.init_weights, phase_name=a.phase_name,
                          settings=settings)


def main(argv: list[str] | None = None) -> int:
    metrics = run_pretraining(parse_args(argv))
    print(json.dumps(metrics, indent=1))
    return 0


if __name__ == "__main__":
    from avio.cli import run_main

    sys.exit(run_main(main))
