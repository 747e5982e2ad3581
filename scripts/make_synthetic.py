"""Render a synthetic EuRoC-style sequence (ASL layout with depth) and print a JSON summary.

    python scripts/make_synthetic.py --out data/synth/room0 --preset euroc_like --seconds 30
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import _bootstrap  # noqa: F401

from avio.data.synthetic import PRESETS, Knobs, generate_sequence
from avio.data.synthetic.scene import SCENES
from avio.errors import AvioError


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command line: output, preset, length, seed, workers and every generator knob."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="output sequence folder (gets mav0/)")
    p.add_argument("--preset", default="euroc_like", choices=sorted(PRESETS))
    p.add_argument("--seconds", type=float, default=10.0, help="camera duration (20 Hz)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="render processes")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    defaults = Knobs()
    for f in dataclasses.fields(Knobs):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        text = f.metadata.get("help", "")
        if f.name == "scene":
            p.add_argument(flag, default=None, choices=SCENES, help="default: the preset's")
        else:
            kind = type(default) if default is not None else str
            p.add_argument(flag, type=kind, default=default, help=f"{text} (default {default})")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Generate the sequence; on bad input print the error and return 2."""
    args = parse_args(argv)
    knobs = {f.name: getattr(args, f.name) for f in dataclasses.fields(Knobs)}
    try:
        summary = generate_sequence(
            args.out, args.preset, args.seconds, args.seed, workers=args.workers,
            overwrite=args.overwrite, progress=not args.no_progress, **knobs,
        )
    except AvioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
