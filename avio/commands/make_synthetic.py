"""Render a synthetic EuRoC-style sequence (ASL layout with depth) and print a JSON summary.

avio-synth --out data/synth/room0 --preset euroc_like --seconds 30
avio-synth --config configs/synthetic/default_sequence.yaml --out data/default_copy
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass

from avio.cli import add_config_args, emit_json, parse_given, print_config, run_main
from avio.config_io import load_config
from avio.data.synthetic import PRESETS, Knobs, generate_sequence
from avio.data.synthetic.scene import SCENES
from avio.errors import ConfigError


@dataclass(frozen=True)
class SyntheticConfig:
    """One sequence: where it goes, preset, length, seed, render processes and every knob."""

    out: str
    preset: str = "euroc_like"
    seconds: float = 10.0  # camera duration (20 Hz)
    seed: int = 0
    workers: int = 1  # render processes (the bytes do not depend on it)
    knobs: Knobs = Knobs()

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(f"preset must be one of {', '.join(map(repr, sorted(PRESETS)))}, "
                              f"got {self.preset!r}")
        if not self.seconds > 0 or self.workers < 1:
            raise ConfigError(f"seconds must be > 0 and workers >= 1, got {self.seconds} and "
                              f"{self.workers}")
        if self.knobs.scene is not None and self.knobs.scene not in SCENES:
            raise ConfigError(f"knobs: scene must be one of {', '.join(SCENES)} (or null), "
                              f"got {self.knobs.scene!r}")


_TOP = ("out", "preset", "seconds", "seed", "workers")
_KNOBS = tuple(f.name for f in dataclasses.fields(Knobs))


def build_parser() -> argparse.ArgumentParser:
    """Output, preset, length, seed, workers and every generator knob."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_config_args(p)
    p.add_argument("--out", help="output sequence folder (gets mav0/; required without --config)")
    p.add_argument("--json", metavar="PATH", help="also write the summary here")
    p.add_argument("--preset", default=SyntheticConfig.preset, choices=sorted(PRESETS))
    p.add_argument("--seconds", type=float, default=SyntheticConfig.seconds,
                   help="camera duration (20 Hz)")
    p.add_argument("--seed", type=int, default=SyntheticConfig.seed)
    p.add_argument("--workers", type=int, default=SyntheticConfig.workers,
                   help="render processes")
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
    return p


def parse_args(argv: list[str] | None = None) -> tuple[SyntheticConfig, argparse.Namespace]:
    """The sequence's config (``--config``'s file, then the options given) and the options."""
    p = build_parser()
    a, given = parse_given(p, argv)
    if a.config is None and "out" not in given:
        p.error("--out is required without --config")
    over = {name: getattr(a, name) for name in _TOP if name in given}
    over.update({f"knobs.{name}": getattr(a, name) for name in _KNOBS if name in given})
    return load_config(a.config, SyntheticConfig, over), a


def main(argv: list[str] | None = None) -> int:
    cfg, a = parse_args(argv)
    if a.print_config:
        return print_config(cfg)
    summary = generate_sequence(
        cfg.out, cfg.preset, cfg.seconds, cfg.seed, workers=cfg.workers,
        overwrite=a.overwrite, progress=not a.no_progress, **dataclasses.asdict(cfg.knobs),
    )
    emit_json(summary, a.json)
    return 0


def cli() -> None:
    """Console entry point ``avio-synth``."""
    sys.exit(run_main(main))
