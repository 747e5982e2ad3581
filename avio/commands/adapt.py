"""Online continual learning: replay a sequence for some epochs, learning while tracking.

The default schedule adapts the learned photometric refiner after the network (the network
itself stays the pre-trained one) and the bias GRU; the safety gate keeps an epoch's weights
only when the far-view error of its held-out frames improves, and rolls them back otherwise
(--no-gate turns it off; its settings are the config file's gate: section).

Writes in --out: adapt_log.csv (epoch, ATE SE(3) and Sim(3), mean losses, epipolar median of
the matches, steps, rollbacks, the gate's criterion and decision, wall time, per sequence),
frontend_adapted.safetensors, refiner_adapted.safetensors (only once the gate kept an epoch)
and bias_adapted.safetensors (load them with --weights / --bias-weights in every script),
trajectories/epochNNN.txt, ate_over_epochs.png, trajectory_before_after.png, tensorboard/ and
checkpoint.pt (--resume continues from it). With --ablation: ablation.md / ablation.json, the
paper's Table 3 (pre-trained and adapted predictors in every combination, --trials seeds).

  python scripts/adapt.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 --epochs 3 \\
      --modules visual,imu --out outputs/adapt_mh01
  python scripts/adapt.py --data ... --out outputs/adapt_mh01 --resume
  python scripts/adapt.py --data ... --out outputs/adapt_mh01 --ablation --trials 3
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from avio.cli import (
    add_bag_args,
    add_config_args,
    add_device_arg,
    parse_config,
    print_config,
    run_main,
    sequence_kwargs,
)

# option dest -> AdaptConfig key
_KEYS = {"epochs": "epochs", "modules": "modules", "mode": "mode", "preset": "preset",
         "max_frames": "max_frames", "eval_every": "eval_every", "seed": "seed"}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="sequence to adapt on (ASL folder or ROS bag)")
    ap.add_argument("--eval", nargs="+", default=[], metavar="DIR",
                    help="sequences evaluated after epochs, never learned on")
    ap.add_argument("--calib", help="sensor.yaml / camchain (needed for a ROS bag)")
    add_bag_args(ap)
    ap.add_argument("--out", required=False, help="output folder")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--modules", type=lambda s: tuple(x for x in s.split(",") if x),
                    default=("visual", "imu"), help="comma-separated: visual, imu")
    ap.add_argument("--mode", choices=("vio", "vo"), default="vio")
    ap.add_argument("--preset", default="cpu",
                    help="learning schedule: cpu (learns within a few epochs) or paper")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--eval-every", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="patch choice of the learning passes")
    ap.add_argument("--no-gate", action="store_true",
                    help="keep every epoch's weights (no safety gate, no held-out frames)")
    ap.add_argument("--weights", help="front-end weights to start from (default: shipped)")
    ap.add_argument("--bias-weights", help="bias GRU weights to start from (default: untrained)")
    ap.add_argument("--resume", action="store_true", help="continue from --out/checkpoint.pt")
    ap.add_argument("--ablation", action="store_true",
                    help="after adapting, Table 3 on --data and --eval sequences")
    ap.add_argument("--trials", type=int, default=3, help="seeds per ablation entry")
    ap.add_argument("--ablation-methods", type=lambda v: tuple(m.strip() for m in v.split(",")),
                    default=None, metavar="M1,M2",
                    help="only these rows of the ablation (e.g. V_PT+I_RW,V_AD+I_RW: the "
                         "pre-trained and the adapted refiner, both with the random-walk bias)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--no-progress", action="store_true")
    add_device_arg(ap, "the learning (front end, bias GRU, torch window; the --ablation runs "
                       "stay on the CPU)")
    add_config_args(ap)
    return ap


def config_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, given: set[str]):  # noqa: ANN201
    """The AdaptConfig: ``--config``'s file, then the options given here."""
    from avio.config_io import load_config
    from avio.eval.adaptation import AdaptConfig

    keys = given if a.config is not None else set(_KEYS)
    over = {key: getattr(a, dest) for dest, key in _KEYS.items() if dest in keys}
    if "modules" in over:
        over["modules"] = list(over["modules"])
    if a.no_gate:
        over["gate.enabled"] = False
    return load_config(a.config, AdaptConfig, over)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    cfg, a = parse_config(parser, argv, config_from_args)
    if a.print_config:
        return print_config(cfg)
    if not a.data or not a.out:
        parser.error("--data and --out are required")
    if a.trials < 1:
        parser.error("--trials must be >= 1")
    if a.ablation_methods is not None and not a.ablation:
        parser.error("--ablation-methods needs --ablation")
    import logging

    from avio.devices import resolve_device
    from avio.errors import DataError
    from avio.eval.adaptation import ablation, adapt
    from avio.threads import set_threads

    resolve_device(a.device)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    for name in ("avio.vio", "avio.learning"):  # per-frame warnings stay out of the log
        logging.getLogger(name).setLevel(logging.ERROR)
    set_threads(a.threads)
    for d in [a.data, *a.eval]:
        if not Path(d).exists():
            raise DataError(d, "sequence not found")
    rows = adapt(a.data, a.eval, cfg, a.out, a.weights, a.bias_weights, resume=a.resume,
                 progress=not a.no_progress, calib=a.calib, topics=sequence_kwargs(a),
                 device=a.device)
    result = {"log": rows}
    if a.ablation:
        result["ablation"] = ablation([a.data, *a.eval], a.out, cfg, a.trials, a.weights,
                                      progress=not a.no_progress, calib=a.calib,
                                      topics=sequence_kwargs(a),
                                      methods=a.ablation_methods)["summary"]
        print((Path(a.out) / "ablation.md").read_text(), file=sys.stderr)
    print(json.dumps(result, indent=2, default=str))
    return 0


def cli() -> None:
    """Console entry point ``avio-adapt``."""
    sys.exit(run_main(main))
