"""Visual-odometry benchmark table: ATE (Sim(3)) and speed per sequence and front end.

python scripts/eval_odometry.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 \
    /work/synth_eval/* --frontend learned klt --json outputs/eval_odometry.json

Each (sequence, front end) run also leaves its TUM trajectory in --out. ``oracle`` (exact
matches from ground-truth depth, synthetic sequences only) gives the tracking loop's ceiling.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import _bootstrap  # noqa: F401

from avio.cli import add_learned_frontend_args
from avio.vio.visual_odometry import VoConfig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", nargs="+", required=True, help="ASL sequence folders")
    p.add_argument("--frontend", nargs="+", default=["learned", "klt"],
                   choices=["learned", "klt", "oracle"])
    add_learned_frontend_args(p, "learned: network calls per round")
    p.add_argument("--start", type=int, default=0, help="first frame of every sequence")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--updates", type=int, default=VoConfig.updates,
                   help="front end + solver rounds per frame (default %(default)s)")
    p.add_argument("--out", default="outputs/eval_odometry", help="folder for trajectories")
    p.add_argument("--json", default=None, help="write the table here too")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)

    import torch

    from avio.data import open_sequence
    from avio.io_utils import atomic_write_text
    from avio.vio.run import evaluate_run, make_frontend, run_visual_odometry, save_trajectory

    torch.set_num_threads(a.threads)
    config = VoConfig(updates=a.updates)
    rows = []
    for data in a.data:
        for name in a.frontend:
            with open_sequence(data, start=a.start) as seq:
                if name == "oracle" and not seq.has_depth:
                    continue
                learned = name == "learned"
                fe = make_frontend(name, a.weights if learned else None,
                                   a.iterations if learned else 1, seq=seq,
                                   input_size=a.input_size if learned else None)
                res = run_visual_odometry(seq, fe, config, a.max_frames)
                ev = evaluate_run(res, seq) or {}
            traj = save_trajectory(res, Path(a.out) / f"{Path(data).name}_{name}.txt")
            row = {"sequence": Path(data).name, "frontend": name, "frames": res["frames"],
                   "fps": res["frames"] / res["wall_s"], "trajectory": str(traj),
                   "network_input_size": getattr(fe, "input_size", None)}
            if ev:
                row.update(ate_sim3_m=ev["ate_sim3"]["rmse"], scale=ev["ate_sim3"]["scale"],
                           path_m=ev["groundtruth_path_m"])
                if "rpe_1m_sim3" in ev:
                    row["rpe_1m_sim3_m"] = ev["rpe_1m_sim3"]["rmse"]
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    out = {"config": dataclasses.asdict(config), "rows": rows}
    text = json.dumps(out, indent=2)
    print(text)
    print("\n| sequence | front end | ATE Sim(3) m | RPE 1 m | frames/s |", file=sys.stderr)
    print("|---|---|---|---|---|", file=sys.stderr)
    for r in rows:
        print(f"| {r['sequence']} | {r['frontend']} | {r.get('ate_sim3_m', float('nan')):.4f} | "
              f"{r.get('rpe_1m_sim3_m', float('nan')):.4f} | {r['fps']:.2f} |", file=sys.stderr)
    if a.json:
        atomic_write_text(a.json, text + "\n")
    return 0


if __name__ == "__main__":
    from avio.cli import run_main

    sys.exit(run_main(main))
