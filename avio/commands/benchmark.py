"""Speed of every stage on this machine (rendering, preintegration, bias step, solvers, network),
and with ``--suite`` the benchmark suite: methods x sequences x trials, each trial in a fresh
process, written as benchmark.json, benchmark.md (Table-1 layout) and ate_vs_fps.png in --out.

    avio-bench [--only NAME ...] [--frontend learned|klt ...] [--threads N] [--json PATH]
    avio-bench --suite quick|full --out DIR [--trials N] [--data DIR ...] [--methods NAME ...]
               [--sequences NAME ...] [--max-frames N] [--workers N] [--device cpu|cuda]
               [--ray [--ray-address ADDR]] [--peer-openvins PATH]

The ``openvins`` row runs OpenVINS's driver binary (shared/peers/rebuild_openvins.sh builds it)
given by --peer-openvins or $AVIO_PEER_OPENVINS; without one the row is skipped with a note.

A suite run that is stopped continues where it stopped: the runs already finished in
DIR/benchmark.json (same method, sequence, seed and config) are skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

from avio.cli import run_main
from avio.devices import DEVICES
from avio.eval.benchmark import BENCHMARKS
from avio.eval.suite import METHODS, SUITES, SuiteOptions, benchmark_suite
from avio.io_utils import atomic_write_text

# suite-only options (dest names): an error without --suite
_SUITE_ONLY = ("out", "trials", "data", "methods", "sequences", "max_frames", "workers",
               "device", "ray", "ray_address", "peer_openvins")


def build_parser() -> argparse.ArgumentParser:
    """The per-stage options and the suite's."""
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    ap.add_argument("--frontend", nargs="+", choices=["learned", "klt"], default=None,
                    help="tracking benchmarks of these front ends only (default: both)")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch CPU threads (default 1; a suite run's trials: 2)")
    ap.add_argument("--json", metavar="PATH", help="also write all results here")
    s = ap.add_argument_group("benchmark suite")
    s.add_argument("--suite", choices=SUITES, help="run the benchmark suite instead")
    s.add_argument("--out", metavar="DIR", help="suite: output folder (required)")
    s.add_argument("--trials", type=int, default=1, help="suite: seeds per cell (default 1)")
    s.add_argument("--data", nargs="+", default=[], metavar="DIR",
                   help="suite: ASL folders that join the suite's sequences")
    s.add_argument("--methods", nargs="+", default=None, metavar="NAME",
                   help=f"suite: only these methods ({', '.join(METHODS)}; default all)")
    s.add_argument("--sequences", nargs="+", default=None, metavar="NAME",
                   help="suite: only these sequences (by name; default all)")
    s.add_argument("--max-frames", type=int, default=None,
                   help="suite: track at most this many frames of each sequence")
    s.add_argument("--workers", type=int, default=1,
                   help="suite: trials at a time on this machine (default 1: timings alone)")
    s.add_argument("--device", default="cpu", metavar="|".join(DEVICES),
                   help="suite: torch device of the trackers (default cpu)")
    s.add_argument("--ray", action="store_true",
                   help="suite: run the trials as Ray tasks (pip install avio[ray])")
    s.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="suite, --ray: an existing cluster's address (default: ray.init() here)")
    s.add_argument("--peer-openvins", default=None, metavar="PATH",
                   help="suite: the OpenVINS asl_driver binary of the openvins row (default "
                        "$AVIO_PEER_OPENVINS; none: the row is skipped)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.suite is not None:
        return run_suite_command(ap, args)
    given = [f"--{d.replace('_', '-')}" for d in _SUITE_ONLY
             if getattr(args, d) != ap.get_default(d)]
    if given:
        ap.error(f"{', '.join(given)} apply to --suite only")
    return run_stage_benchmarks(args)


def run_suite_command(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--suite``: the methods x sequences x trials runs and their report."""
    if args.only or args.frontend or args.json:
        ap.error("--only, --frontend and --json apply to the per-stage benchmarks only")
    if args.out is None:
        ap.error("--suite needs --out DIR")
    opts = SuiteOptions(
        suite=args.suite, out=args.out, trials=args.trials, data=tuple(args.data),
        methods=tuple(args.methods or METHODS),
        sequences=None if args.sequences is None else tuple(args.sequences),
        max_frames=args.max_frames, threads=args.threads or 2, device=args.device,
        workers=args.workers, ray=args.ray, ray_address=args.ray_address,
        peer_openvins=args.peer_openvins)
    doc = benchmark_suite(opts)
    failed = sum(r.get("status") == "failed" for r in doc["runs"])
    print(f"wrote {args.out}/benchmark.json, benchmark.md, ate_vs_fps.png "
          f"({len(doc['runs'])} runs, {failed} failed)", file=sys.stderr)
    return 0


def run_stage_benchmarks(args: argparse.Namespace) -> int:
    """The per-stage micro benchmarks (``BENCHMARKS``), as before the suite."""
    from avio.threads import set_threads

    threads = args.threads or 1
    set_threads(threads)
    results = {"machine": {"cpus": os.cpu_count(), "torch_threads": threads,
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
