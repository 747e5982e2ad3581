"""Ceilings of Table 3: track with a perfect bias predictor, Lucas-Kanade-refined or exact
matches, with frozen pre-trained weights (no learning). Writes ceilings.md / ceilings.json in
--out; a rerun with the same --out skips the runs already there.

  python scripts/ceilings.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 \\
      --out outputs/ceilings_mh01 --trials 3
  python scripts/ceilings.py --data data/domain_shift/shift_s950 data/domain_shift/shift_s952 \\
      --out outputs/ceilings_shift

Rows (each keeps the network's patches and confidences): V_PT+I_RW the pre-trained system,
I_GT the ground-truth bias as the learned bias (needs bias columns), V_LK the network's targets
refined by Lucas-Kanade, V_GT the exact targets from depth (synthetic sequences), and the
visual-only (VO) rows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from avio.cli import add_bag_args, run_main, sequence_kwargs


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, metavar="DIR",
                    help="sequences with ground truth (ASL folders or ROS bags)")
    ap.add_argument("--calib", help="sensor.yaml / camchain (needed for a ROS bag)")
    add_bag_args(ap)
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--trials", type=int, default=3, help="seeds (patch choice) per row")
    ap.add_argument("--methods", type=lambda s: tuple(x for x in s.split(",") if x),
                    default=None, help="comma-separated rows to run (default: all)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--weights", help="front-end weights (default: shipped)")
    ap.add_argument("--config", metavar="FILE", help="YAML adaptation config (its vio section)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.trials < 1:
        parser.error("--trials must be >= 1")
    if a.max_frames is not None and a.max_frames < 2:
        parser.error("--max-frames must be >= 2")
    import logging

    from avio.config_io import load_config
    from avio.errors import DataError
    from avio.eval.adaptation import AdaptConfig
    from avio.eval.ceilings import ceilings
    from avio.threads import set_threads

    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    for name in ("avio.vio", "avio.learning"):  # per-frame warnings stay out of the log
        logging.getLogger(name).setLevel(logging.ERROR)
    set_threads(a.threads)
    for d in a.data:
        if not Path(d).exists():
            raise DataError(d, "sequence not found")
    cfg = load_config(a.config, AdaptConfig, {"max_frames": a.max_frames})
    doc = ceilings(a.data, a.out, cfg, a.trials, a.weights, progress=not a.no_progress,
                   calib=a.calib, methods=a.methods, topics=sequence_kwargs(a))
    print((Path(a.out) / "ceilings.md").read_text(), file=sys.stderr)
    print(json.dumps(doc["summary"], indent=2))
    return 0


def cli() -> None:
    """Console entry point ``avio-ceilings``."""
    sys.exit(run_main(main))
