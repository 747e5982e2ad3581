"""Speed of every stage on this machine: rendering, preintegration, bias step, solvers, network.

    avio-bench [--only NAME ...] [--frontend learned|klt ...] [--threads N] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

from avio.cli import run_main
from avio.eval.benchmark import BENCHMARKS
from avio.io_utils import atomic_write_text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    ap.add_argument("--frontend", nargs="+", choices=["learned", "klt"], default=None,
                    help="tracking benchmarks of these front ends only (default: both)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--json", metavar="PATH", help="also write all results here")
    args = ap.parse_args(argv)
    from avio.threads import set_threads

    set_threads(args.threads)
    results = {"machine": {"cpus": os.cpu_count(), "torch_threads": args.threads,
                           "torch": torch.__version__, "load_avg_1min": os.getloadavg()[0]}}
    names = args.only or list(BENCHMARKS)
    if args.frontend:
        names = [n for n in names
                 if not n.startswith("tracking_") or n.split("_")[1] in args.frontend]
    for name in names:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        results[name] = BENCHMARKS[name]()
        print(f"{name}: {json.dumps(results[name])}", flush=True)
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2) + "\n")
    return 0


def cli() -> None:
    """Console entry point ``avio-bench``."""
    sys.exit(run_main(main))
