"""Real-IMU check: torch vs GTSAM preintegration, and how well each bias model explains the IMU.

    python scripts/imu_eval.py --data ../shared/data/euroc_imu_gt --json imu_eval.json

``--data`` takes sequence folders (holding ``mav0/``) or folders of them.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import _bootstrap  # noqa: F401
import torch

from avio.data.types import ImuNoise
from avio.errors import AvioError, ConfigError
from avio.eval.imu_bias import evaluate_bias_models, time_preintegration
from avio.io_utils import atomic_write_text

MODELS = ("zero", "constant", "learned", "learned_recursive", "oracle")


def _sequences(paths: list[str]) -> list[Path]:
    seqs = []
    for p in map(Path, paths):
        if (p / "mav0").is_dir():
            seqs.append(p)
        elif p.is_dir() and any((c / "mav0").is_dir() for c in p.iterdir()):
            seqs.extend(sorted(c for c in p.iterdir() if (c / "mav0").is_dir()))
        else:
            raise ConfigError(f"{p}: neither a sequence folder (with mav0/) nor a folder of them")
    return seqs


def _write_json(path: Path | None, data: dict) -> None:
    if path is not None:
        atomic_write_text(path, json.dumps(data, indent=2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", nargs="+", required=True, help="sequence folders or their parent")
    ap.add_argument("--json", type=Path, metavar="PATH",
                    help="also write the results here (updated after every sequence)")
    ap.add_argument("--interval", type=float, default=0.1, help="keyframe interval (s)")
    ap.add_argument("--const-seconds", type=float, default=10.0,
                    help="seconds used to fit the constant bias")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--duration", type=float, default=None, help="only the first seconds")
    ap.add_argument("--no-recursive", action="store_true",
                    help="skip the learned variant fed back its own predictions")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        seqs = _sequences(args.data)
        results: dict = {"settings": {k: v for k, v in vars(args).items() if k != "json"}}
        results["settings"]["json"] = None if args.json is None else str(args.json)
        results["sequences"] = {}
        for seq in seqs:
            t0 = time.perf_counter()
            print(f"[imu_eval] {seq.name} ...", file=sys.stderr, flush=True)
            res = evaluate_bias_models(seq, interval_s=args.interval,
                                       const_seconds=args.const_seconds, lr=args.lr,
                                       seed=args.seed, duration_s=args.duration,
                                       recursive=not args.no_recursive, progress=True)
            res["wall_s"] = time.perf_counter() - t0
            results["sequences"][seq.name] = res
            _write_json(args.json, results)
    except AvioError as exc:
        print(f"imu_eval: {exc}", file=sys.stderr)
        return 2
    params = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                      gyro_random_walk=2e-5)
    timing = {
        "preint_fwd_bwd_10x10_float32_ms": 1e3 * time_preintegration(params),
        "preint_fwd_bwd_10x10_float64_ms": 1e3 * time_preintegration(params, dtype=torch.float64),
    }
    steps = [m["step_ms"] for r in results["sequences"].values() for k, m in r["models"].items()
             if "step_ms" in m]
    timing["bias_predictor_step_ms_mean"] = sum(steps) / max(len(steps), 1)
    results["timing"] = timing
    results["summary"] = _summary(results["sequences"])
    _write_json(args.json, results)
    _print_table(results)
    return 0


def _summary(seqs: dict) -> dict:
    """How many sequences the learned predictor beats zero / constant bias on, per metric."""
    out = {}
    for base in ("zero", "constant"):
        for metric in ("rms_rot_rad", "rms_vel_mps", "rms_pos_m"):
            wins = sum(r["models"]["learned"][metric] < r["models"][base][metric]
                       for r in seqs.values())
            out[f"learned_beats_{base}_{metric}"] = f"{wins}/{len(seqs)}"
    return out


def _print_table(results: dict) -> None:
    head = f"{'sequence':<16} {'model':<18} {'rot [mrad]':>10} {'vel [mm/s]':>10} {'pos [mm]':>9}"
    print(head)
    print("-" * len(head))
    for name, r in results["sequences"].items():
        for m in MODELS:
            if m in r["models"]:
                x = r["models"][m]
                print(f"{name:<16} {m:<18} {1e3 * x['rms_rot_rad']:10.4f} "
                      f"{1e3 * x['rms_vel_mps']:10.3f} {1e3 * x['rms_pos_m']:9.4f}")
        d = r["max_abs_diff_vs_gtsam"]
        print(f"{'':<16} vs gtsam: dR {d['rot']:.1e} dp {d['pos']:.1e} dv {d['vel']:.1e} "
              f"H {d['H_bias']:.1e} cov(rel) {d['cov_rel']:.1e}; {r['n_valid']}/{r['n_intervals']} "
              f"intervals valid, velocity: {r['velocity_source']}")
    t = results["timing"]
    print(f"preintegration fwd+bwd, 10 intervals x 10 samples: "
          f"{t['preint_fwd_bwd_10x10_float32_ms']:.2f} ms (float32), "
          f"{t['preint_fwd_bwd_10x10_float64_ms']:.2f} ms (float64); "
          f"bias predictor online step: {t['bias_predictor_step_ms_mean']:.1f} ms")
    for k, v in results["summary"].items():
        print(f"{k}: {v}")


if __name__ == "__main__":
    sys.exit(main())
