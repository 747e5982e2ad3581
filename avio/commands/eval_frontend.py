"""Front-end quality on synthetic sequences with ground truth (EPE before/after, confidence).

avio-eval-frontend --config configs/eval/frontend_synth_eval.yaml
avio-eval-frontend --data data/synth_eval --frontend learned klt --json outputs/eval.json
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from avio.cli import (
    add_config_args,
    add_learned_frontend_args,
    emit_json,
    parse_config,
    print_config,
    run_main,
)
from avio.config_io import load_config, portable_path
from avio.errors import ConfigError
from avio.eval.frontend import EvalProtocol
from avio.learning.edge_problem import Perturbation

FRONTENDS = ("learned", "klt")


@dataclass(frozen=True)
class FrontendEvalConfig:
    """One evaluation: sequences, front ends, the learned one's settings, the protocol."""

    data: tuple[str, ...]
    frontend: tuple[Literal["learned", "klt"], ...] = ("learned",)
    weights: str | None = None  # None: the shipped weights
    iterations: int = 1  # learned: network calls per edge
    input_size: tuple[int, int] | None = None  # learned: largest image it sees (W, H)
    threads: int = 1
    json: str | None = None  # also write the results here
    protocol: EvalProtocol = EvalProtocol()

    def __post_init__(self) -> None:
        if not self.data:
            raise ConfigError("data must list at least one folder")
        if not self.frontend:
            raise ConfigError("frontend must list at least one of 'learned', 'klt'")
        if self.iterations < 1 or self.threads < 1:
            raise ConfigError(f"iterations and threads must be >= 1, got {self.iterations} and "
                              f"{self.threads}")
        if self.input_size is not None and min(self.input_size) < 16:
            raise ConfigError(f"input_size must be at least 16 x 16, got {self.input_size}")
        pr = self.protocol
        if min(pr.clips_per_sequence, pr.patches, pr.max_stride) < 1 or pr.clip_len < 2:
            raise ConfigError("protocol: clips_per_sequence, patches and max_stride must be >= 1, "
                              "clip_len >= 2")


_KEYS = {
    "data": "data", "frontend": "frontend", "weights": "weights", "iterations": "iterations",
    "input_size": "input_size", "threads": "threads", "json": "json",
    "clips": "protocol.clips_per_sequence", "clip_len": "protocol.clip_len",
    "patches": "protocol.patches", "seed": "protocol.seed",
    "rot_deg": "protocol.perturbation.rot_deg", "trans_m": "protocol.perturbation.trans_m",
    "log_inv_depth": "protocol.perturbation.log_inv_depth",
}


def build_parser() -> argparse.ArgumentParser:
    """Every option; defaults shown are :class:`FrontendEvalConfig`'s."""
    pr, pt = EvalProtocol, Perturbation
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_config_args(p)
    p.add_argument("--data", nargs="+", help="folders of ASL sequences with depth (required "
                                            "without --config)")
    p.add_argument("--json", metavar="PATH", help="also write the results here")
    p.add_argument("--frontend", nargs="+", choices=[*FRONTENDS, "both"], default=["learned"],
                   help="front ends to evaluate ('both' = learned klt)")
    add_learned_frontend_args(p, "learned: network calls per edge", tracking=False)
    p.add_argument("--clips", type=int, default=pr.clips_per_sequence, help="clips per sequence")
    p.add_argument("--clip-len", type=int, default=pr.clip_len)
    p.add_argument("--patches", type=int, default=pr.patches)
    p.add_argument("--rot-deg", type=float, default=pt.rot_deg)
    p.add_argument("--trans-m", type=float, default=pt.trans_m)
    p.add_argument("--log-inv-depth", type=float, default=pt.log_inv_depth)
    p.add_argument("--seed", type=int, default=pr.seed)
    p.add_argument("--threads", type=int, default=1)
    return p


def config_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, given: set[str]
                     ) -> FrontendEvalConfig:
    """The evaluation's config: ``--config``'s file, then the options given here."""
    if a.config is None and "data" not in given:
        p.error("--data is required without --config")
    if "frontend" in given:
        a.frontend = [n for name in a.frontend
                      for n in (FRONTENDS if name == "both" else (name,))]
        a.frontend = list(dict.fromkeys(a.frontend))
    over = {key: getattr(a, dest) for dest, key in _KEYS.items() if dest in given}
    return load_config(a.config, FrontendEvalConfig, over)


def main(argv: list[str] | None = None) -> int:
    cfg, a = parse_config(build_parser(), argv, config_from_args)
    if a.print_config:
        return print_config(cfg)

    from avio.eval.frontend import evaluate, protocol_dict
    from avio.learning.checkpoint import default_weights_path, read_metadata
    from avio.learning.flow_data import find_sequences
    from avio.threads import set_threads
    from avio.vio.run import make_frontend

    set_threads(cfg.threads)
    sequences = [s for d in cfg.data for s in find_sequences(d)]
    weights = Path(cfg.weights) if cfg.weights else default_weights_path()
    out: dict = {"data": [portable_path(s.root) for s in sequences],
                 "protocol": protocol_dict(cfg.protocol), "results": {}}
    if "learned" in cfg.frontend:
        # every clip's edges are predicted once, from their own start: nothing to reuse
        fe = make_frontend("learned", weights, cfg.iterations, input_size=cfg.input_size,
                           edge_reuse_px=0.0)
        meta = read_metadata(weights)
        # a fine-tuned file's "steps" count its last phase only; "total_steps" all phases
        out["weights"] = {"path": portable_path(weights),
                          "steps": meta.get("total_steps", meta.get("steps")),
                          "iterations": cfg.iterations, "max_input_size": fe.max_input_size}
        out["results"]["learned"] = evaluate(fe, sequences, cfg.protocol)
    if "klt" in cfg.frontend:
        out["results"]["klt"] = evaluate(make_frontend("klt"), sequences, cfg.protocol)
    emit_json(out, cfg.json)
    return 0


def cli() -> None:
    """Console entry point ``avio-eval-frontend``."""
    sys.exit(run_main(main))
