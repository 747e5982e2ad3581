"""Average front-end weight files uniformly (a model soup) and write the result with lineage.

python scripts/average_weights.py runs/phase8.safetensors runs/phase9.safetensors \
    --out avio/weights/frontend_cpu.safetensors --phase-name "average of phase8 and phase9"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import _bootstrap  # noqa: F401

from avio.learning.checkpoint import export_weights
from avio.learning.weight_average import average_frontends, average_lineage


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("weights", nargs="+", help="two or more safetensors files with one config")
    p.add_argument("--out", required=True, help="the averaged safetensors file (+ .json)")
    p.add_argument("--phase-name", default=None,
                   help="name of the averaging step in the lineage (default: names the inputs)")
    a = p.parse_args(argv)
    if len(a.weights) < 2:
        p.error("give at least two weight files")
    net = average_frontends(a.weights)
    name = a.phase_name or "average of " + ", ".join(Path(w).name for w in a.weights)
    info = average_lineage(a.weights, name)
    export_weights(net, a.out, info)
    print(f"wrote {a.out}: mean of {len(a.weights)} files, total_steps {info['total_steps']}")
    return 0


if __name__ == "__main__":
    from avio.cli import run_main

    sys.exit(run_main(main))
