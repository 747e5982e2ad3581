"""Main job: track a sequence with monocular visual odometry and write its trajectory.

With no arguments it renders (or reuses) the built-in synthetic sequence and tracks it with the
shipped front-end weights. Outputs in --out: trajectory.txt (TUM), summary.json and, with
ground truth, trajectory.png. The trajectory is scale-free (visual only): the headline error is
ATE after Sim(3) alignment. The IMU is read and checked but not yet fused (VIO lands later).

  python scripts/run_sequence.py
  python scripts/run_sequence.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 \
      --frontend klt --out outputs/mh01_klt
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import _bootstrap  # noqa: F401

from avio.cli import add_learned_frontend_args, add_tracking_args, tracking_config
from avio.data.default_sequence import DEFAULT_PRESET, DEFAULT_SECONDS, DEFAULT_SEED
from avio.vio.run import FRONTENDS


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="ASL folder or ROS bag (default: the built-in synthetic one)")
    ap.add_argument("--calib", help="sensor.yaml / camchain (needed for a ROS bag)")
    ap.add_argument("--preset", default=DEFAULT_PRESET, help="preset of the default sequence")
    ap.add_argument("--seconds", type=float, default=DEFAULT_SECONDS)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--frontend", choices=FRONTENDS, default="learned")
    add_learned_frontend_args(ap, "learned: network calls per round (each re-reads the "
                                  "correlation at the previous call's targets)")
    ap.add_argument("--start", type=int, default=0, help="first frame")
    ap.add_argument("--max-frames", type=int, default=None, help="track at most this many")
    ap.add_argument("--window", type=int, default=10, help="frames in the sliding window")
    add_tracking_args(ap)
    ap.add_argument("--out", default=None, help="output folder (default: outputs/<name>_<fe>)")
    ap.add_argument("--json", help="also write the summary here")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch

    from avio.data import open_sequence
    from avio.data.default_sequence import ensure_default_sequence
    from avio.eval.trajectory import Trajectory
    from avio.io_utils import atomic_write_text
    from avio.vio.run import evaluate_run, make_frontend, run_visual_odometry, save_trajectory

    torch.set_num_threads(args.threads)
    config = tracking_config(args, window=args.window)
    frontend = make_frontend(args.frontend, args.weights, args.iterations,
                             input_size=args.input_size)
    if args.data is None:
        path, gen = ensure_default_sequence(args.preset, args.seconds, args.seed)
        print(f"default sequence: {path}" + (" (rendered now)" if gen else " (reused)"),
              file=sys.stderr)
    else:
        path = Path(args.data)
    out = Path(args.out) if args.out else Path("outputs") / f"{Path(path).name}_{args.frontend}"
    with open_sequence(path, calib=args.calib, start=args.start) as seq:
        summary = {"sequence": seq.summary(), "frontend": args.frontend,
                   "config": dataclasses.asdict(config)}
        result = run_visual_odometry(seq, frontend, config, args.max_frames,
                                     progress=not args.no_progress)
        summary["network_input_size"] = getattr(frontend, "input_size", None)
        traj_path = save_trajectory(result, out / "trajectory.txt")
        summary["tracking"] = {"frames": result["frames"], "wall_s": result["wall_s"],
                               "fps": result["frames"] / result["wall_s"],
                               "timing": result["timing"], "trajectory": str(traj_path)}
        metrics = evaluate_run(result, seq)
        if metrics is not None:
            summary["metrics"] = metrics
            if not args.no_plot:
                from avio.eval.plot import plot_trajectory

                est = Trajectory(result["t_ns"], result["p_wb"], result["R_wb"])
                png = plot_trajectory(out / "trajectory.png", est,
                                      Trajectory.from_groundtruth(seq.groundtruth), "sim3",
                                      f"{Path(path).name}, {args.frontend} front end")
                summary["plot"] = str(png)
    text = json.dumps(summary, indent=2, default=str)
    atomic_write_text(out / "summary.json", text + "\n")
    if args.json:
        atomic_write_text(args.json, text + "\n")
    print(text)
    if metrics is not None:
        a = metrics["ate_sim3"]
        print(f"ATE (Sim(3)) {a['rmse']:.4f} m over {a['n']} poses, "
              f"{summary['tracking']['fps']:.1f} frames/s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    from avio.cli import run_main

    sys.exit(run_main(main))
