"""Main job. With no arguments: render (or reuse) the default synthetic sequence and summarise it.

The VIO pipeline replaces the summary with tracking once it lands; until then this is the
foundation's end-to-end check that generation and reading agree.
"""

from __future__ import annotations

import argparse
import json
import sys

import _bootstrap  # noqa: F401

from avio.data.default_sequence import DEFAULT_PRESET, DEFAULT_SECONDS, DEFAULT_SEED
from avio.errors import AvioError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", help="ASL folder or ROS bag (default: the built-in synthetic one)")
    ap.add_argument("--preset", default=DEFAULT_PRESET, help="preset of the default sequence")
    ap.add_argument("--seconds", type=float, default=DEFAULT_SECONDS)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--json", help="also write the summary to this file")
    args = ap.parse_args(argv)

    from avio.data import open_sequence
    from avio.data.default_sequence import ensure_default_sequence

    try:
        if args.data is None:
            path, gen = ensure_default_sequence(args.preset, args.seconds, args.seed)
            print(f"default sequence: {path}" + (" (rendered now)" if gen else " (reused)"),
                  file=sys.stderr)
        else:
            path, gen = args.data, None
        with open_sequence(path) as seq:
            summary = seq.summary()
        if gen is not None:
            summary["render_fps"] = gen.get("render_fps")
    except AvioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(summary, indent=2, default=str)
    print(text)
    if args.json:
        from avio.io_utils import atomic_write_text

        atomic_write_text(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
