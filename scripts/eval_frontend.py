"""Front-end quality on synthetic sequences with ground truth (EPE before/after, confidence).

python scripts/eval_frontend.py --data /work/synth_eval --json eval.json \
    [--frontend learned|klt|both]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import _bootstrap  # noqa: F401
import torch

from avio.cli import add_learned_frontend_args
from avio.frontend.evaluate import EvalProtocol, evaluate, protocol_dict
from avio.io_utils import atomic_write_text
from avio.learning.checkpoint import default_weights_path, read_metadata
from avio.learning.flow_data import find_sequences
from avio.learning.pretrain import Perturbation
from avio.vio.run import make_frontend


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", nargs="+", required=True, help="folders of ASL sequences with depth")
    p.add_argument("--json", default=None, help="write the results here too")
    p.add_argument("--frontend", choices=["learned", "klt", "both"], default="learned")
    add_learned_frontend_args(p, "learned: network calls per edge")
    p.add_argument("--clips", type=int, default=8, help="clips per sequence")
    p.add_argument("--clip-len", type=int, default=5)
    p.add_argument("--patches", type=int, default=48)
    p.add_argument("--rot-deg", type=float, default=1.5)
    p.add_argument("--trans-m", type=float, default=0.08)
    p.add_argument("--log-inv-depth", type=float, default=0.3)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    sequences = [s for d in a.data for s in find_sequences(d)]
    protocol = EvalProtocol(a.clips, a.clip_len, a.patches, seed=a.seed,
                            perturbation=Perturbation(a.rot_deg, a.trans_m, a.log_inv_depth))
    weights = Path(a.weights) if a.weights else default_weights_path()
    out: dict = {"data": [str(s.root) for s in sequences], "protocol": protocol_dict(protocol),
                 "results": {}}
    if a.frontend in ("learned", "both"):
        fe = make_frontend("learned", weights, a.iterations, input_size=a.input_size)
        meta = read_metadata(weights)
        # a fine-tuned file's "steps" count its last phase only; "total_steps" all phases
        out["weights"] = {"path": str(weights),
                          "steps": meta.get("total_steps", meta.get("steps")),
                          "iterations": a.iterations, "max_input_size": fe.max_input_size}
        out["results"]["learned"] = evaluate(fe, sequences, protocol)
    if a.frontend in ("klt", "both"):
        out["results"]["klt"] = evaluate(make_frontend("klt"), sequences, protocol)
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        atomic_write_text(a.json, text + "\n")
    return 0


if __name__ == "__main__":
    from avio.cli import run_main

    sys.exit(run_main(main))
