"""Fault matrix: run the main job on copies of a sequence with one fault each, as a user would.

For each sequence (default: the built-in synthetic one and, when present, the MH_01 excerpt)
it runs ``scripts/run_sequence.py`` as a subprocess on a clean copy and on every faulted copy
(``avio.eval.faults``), and classifies what a user sees: a clear error (exit code 2 and exactly
one ``error: <file>: <problem>`` line on stderr, naming the broken file), a recovered run
(a complete, finite trajectory with ATE within ``--factor`` x the clean run's + ``--floor``
metres) or a degraded one (complete and finite, ATE worse). Writes ``faults.json`` and
``faults.md`` into ``--out`` after every row (atomically: an interrupted matrix keeps the rows
it has).

  python scripts/fault_matrix.py --out outputs/faults
  python scripts/fault_matrix.py --out outputs/faults_quick --quick --max-frames 60
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from avio.config_io import repo_root
from avio.data.default_sequence import DEFAULT_PRESET, DEFAULT_SECONDS, DEFAULT_SEED
from avio.errors import ConfigError

MH01 = Path("euroc") / "MH_01_easy_frames_100-699"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for faults.json, faults.md, the runs")
    ap.add_argument("--data", nargs="+", default=None,
                    help="ASL sequences (default: the built-in synthetic one and the MH_01 "
                         "excerpt under $AVIO_SHARED_DATA or ../shared/data, if present)")
    ap.add_argument("--max-frames", type=int, default=120,
                    help="frames of each copy (default %(default)s)")
    ap.add_argument("--at", type=float, default=0.6,
                    help="where in the copy a fault goes, as a fraction (default %(default)s)")
    ap.add_argument("--quick", action="store_true", help="the reduced matrix (the test suite's)")
    ap.add_argument("--faults", nargs="+", default=None, metavar="NAME",
                    help="only these faults (names as in faults.md)")
    ap.add_argument("--frontend", choices=("learned", "klt"), default="learned")
    ap.add_argument("--factor", type=float, default=3.0,
                    help="recovered: ATE <= factor x clean + floor (default %(default)s)")
    ap.add_argument("--floor", type=float, default=0.05, help="metres (default %(default)s)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of each run")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    ap.add_argument("--keep", action="store_true", help="keep the faulted copies and run folders")
    args = ap.parse_args(argv)
    if args.max_frames is not None and args.max_frames < 30:
        raise ConfigError("--max-frames must be at least 30 (the faults need room)")
    if not 0.0 < args.at < 1.0:
        raise ConfigError(f"--at must lie in (0, 1), got {args.at}")
    return args


@dataclass
class RunResult:
    """What one run_sequence subprocess showed: exit code, stderr, its output folder."""

    rc: int
    stderr: str
    out: Path
    wall_s: float


def run_command() -> list[str]:
    """How to start the main job: ``scripts/run_sequence.py`` of the checkout, else the
    installed module."""
    root = repo_root()
    if root is not None and (root / "scripts" / "run_sequence.py").is_file():
        return [sys.executable, str(root / "scripts" / "run_sequence.py")]
    return [sys.executable, "-c", "from avio.commands.run_sequence import cli; cli()"]


def run_sequence(data: Path, out: Path, args: argparse.Namespace, extra: list[str]
                 ) -> RunResult:
    """Run the main job on ``data`` into ``out`` (no progress bar, no plot)."""
    cmd = [*run_command(), "--data", str(data), "--out", str(out), "--no-progress",
           "--no-plot", "--threads", str(args.threads)]
    if "--frontend" not in extra:
        cmd += ["--frontend", args.frontend]
    t0 = time.perf_counter()
    try:
        p = subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=args.timeout,
                           env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired as exc:
        err = exc.stderr.decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        return RunResult(-9, err + f"\n(timeout after {args.timeout:g} s)", out,
                         time.perf_counter() - t0)
    return RunResult(p.returncode, p.stderr, out, time.perf_counter() - t0)


def clear_error_line(res: RunResult, culprit: Path | None) -> str | None:
    """The one ``error: <file>: <problem>`` line if ``res`` is a clear error naming
    ``culprit``, else None."""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    if res.rc != 2 or len(errors) != 1 or "Traceback" in res.stderr:
        return None
    line = errors[0]
    if ": " not in line[len("error: "):]:
        return None
    if culprit is not None and culprit.name not in line:
        return None
    return line


def trajectory_facts(out: Path) -> tuple[bool, int, float | None]:
    """(complete and finite, poses, SE(3) ATE) of a finished run's folder."""
    summary_path, traj_path = out / "summary.json", out / "trajectory.txt"
    if not (summary_path.is_file() and traj_path.is_file()):
        return False, 0, None
    summary = json.loads(summary_path.read_text())
    rows = [ln.split() for ln in traj_path.read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    finite = all(len(r) == 8 and all(math.isfinite(float(x)) for x in r) for r in rows)
    complete = len(rows) == summary["tracking"]["frames"] == summary["sequence"]["frames"]
    ate = summary.get("ate_rmse_se3_m")
    ate = float(ate) if ate is not None and math.isfinite(float(ate)) else None
    return finite and complete, len(rows), ate


def classify(res: RunResult, culprit: Path | None, clean_ate: float | None,
             args: argparse.Namespace) -> tuple[str, float | None, str, int]:
    """(observed, ATE, detail, poses) of one run."""
    if res.rc == 2:
        line = clear_error_line(res, culprit)
        if line is not None:
            return "clear error", None, line, 0
        return "unclear error", None, _tail(res.stderr), 0
    if res.rc != 0:
        return f"crash (exit {res.rc})", None, _tail(res.stderr), 0
    ok, poses, ate = trajectory_facts(res.out)
    if not (res.out / "summary.json").is_file():
        return "no summary.json", None, _tail(res.stderr), 0
    warnings = sum(ln.startswith("warning: ") for ln in res.stderr.splitlines())
    detail = f"{warnings} warning lines" + (f"; {_first_warning(res.stderr)}" if warnings else "")
    reinit = json.loads((res.out / "summary.json").read_text()).get("reinitialisations")
    if reinit:
        detail += f"; {reinit} re-initialisations"
    if not ok:
        return "incomplete or non-finite trajectory", ate, detail, poses
    if ate is None:
        return "degraded", None, detail + "; no ATE", poses
    if clean_ate is not None and ate <= args.factor * clean_ate + args.floor:
        return "recovered", ate, detail, poses
    return "degraded", ate, detail, poses


def _tail(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1][:300] if lines else ""


def _first_warning(text: str) -> str:
    line = next(ln for ln in text.splitlines() if ln.startswith("warning: "))
    return line[:200]


def passes(expected: str, observed: str) -> bool:
    """A row passes when it shows what was expected (recovered counts as degraded too)."""
    return observed == expected or (expected == "degraded" and observed == "recovered")


def default_sequences() -> list[Path]:
    """The built-in synthetic sequence (rendered if needed) and the MH_01 excerpt if present."""
    from avio.data.default_sequence import ensure_default_sequence

    path, _ = ensure_default_sequence(DEFAULT_PRESET, DEFAULT_SECONDS, DEFAULT_SEED)
    seqs = [path]
    root = repo_root()
    shared = Path(os.environ.get("AVIO_SHARED_DATA", (root or Path.cwd()).parent / "shared"
                                 / "data"))
    if (shared / MH01).is_dir():
        seqs.append(shared / MH01)
    return seqs


def render_markdown(rows: list[dict], args: argparse.Namespace, omitted: list[tuple[str, str]]
                    ) -> str:
    """faults.md: how the matrix was run, the table, and what it leaves out."""
    from avio.eval.faults import FAULTS

    n_pass = sum(r["pass"] for r in rows)
    out = [
        "# Fault matrix", "",
        "Generated by `python scripts/fault_matrix.py` "
        f"(`--max-frames {args.max_frames}`, front end `{args.frontend}`"
        f"{', --quick' if args.quick else ''}): each row is one copy of the sequence with one "
        "fault, run through `scripts/run_sequence.py` as a subprocess.", "",
        "- **clear error**: exit code 2 and exactly one line `error: <file>: <problem>` on "
        "stderr, naming the broken file, no traceback.",
        f"- **recovered**: a complete (every frame the sequence exposes), finite trajectory with "
        f"SE(3) ATE <= {args.factor:g} x the clean run's + {args.floor:g} m.",
        "- **degraded**: complete and finite, ATE worse (reported). A row expecting "
        "`degraded` also passes when it recovered.", "",
        f"**{n_pass} of {len(rows)} rows pass.**", "",
        "| sequence | fault | expected | observed | ATE SE(3) m | clean ATE m | pass | detail |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(f"| {r['sequence']} | {r['fault']} | {r['expected']} | {r['observed']} | "
                   f"{_num(r['ate_se3_m'])} | {_num(r['clean_ate_se3_m'])} | "
                   f"{'yes' if r['pass'] else '**no**'} | {_md(r['detail'])} |")
    out += ["", "## The faults and what avio does with them", "",
            "| fault | injected | expected |", "|---|---|---|"]
    out += [f"| {f.name} | {f.what} | {f.expected} |" for f in FAULTS]
    out += ["", POLICY, "", "## Not in the matrix", ""]
    out += [f"- **{name}**: {why}" for name, why in omitted]
    return "\n".join(out) + "\n"


POLICY = (
    "The readers repair, each with one `warning: <file>: <problem>` line on stderr: an image "
    "that is missing, truncated, corrupt (PNG checksums, checked for every image at opening) "
    "or of another size is skipped (at most 5 % of the frames and 3 in a row, else a clear "
    "error); a frame or IMU sample repeating the previous timestamp is dropped; IMU samples "
    "with NaN and single-sample spikes are dropped; IMU gaps up to 0.25 s are bridged by "
    "linear interpolation (`avio/data/imu_repair.py`). Timestamps that go backwards, a longer "
    "IMU gap, a calibration whose resolution the images do not have, empty files and bad "
    "configs or weights stop with a clear error naming the file. Image content faults (black, "
    "white, blurred, textureless frames), a sudden fast rotation and a clock offset are left to "
    "the tracker: they are expected to degrade the run, not to stop it (re-initialisations, "
    "if any, are in the detail column).")


def _num(x: float | None) -> str:
    return "" if x is None else f"{x:.4f}"


def _md(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")[:160]


def write_results(out: Path, rows: list[dict], args: argparse.Namespace,
                  omitted: list[tuple[str, str]]) -> None:
    """faults.json and faults.md, atomically (called after every row)."""
    from avio.io_utils import atomic_write_text

    atomic_write_text(out / "faults.json", json.dumps(rows, indent=2) + "\n")
    atomic_write_text(out / "faults.md", render_markdown(rows, args, omitted))


def run_matrix(args: argparse.Namespace) -> list[dict]:
    """Every (sequence, fault) row, written out as it completes; progress on stderr."""
    from avio.eval.faults import FAULTS, OMITTED, NotFeasibleError, copy_sequence, fault

    faults = [fault(n) for n in args.faults] if args.faults else [
        f for f in FAULTS if f.quick or not args.quick]
    seqs = [Path(d) for d in args.data] if args.data else default_sequences()
    out = Path(args.out)
    work = out / "work"
    rows: list[dict] = []
    omitted = list(OMITTED)
    total = len(seqs) * (len(faults) + 1)
    for seq in seqs:
        name = seq.name
        clean_dir = copy_sequence(seq, work / name / "clean" / "data", args.max_frames)
        res = run_sequence(clean_dir, work / name / "clean" / "run", args, [])
        obs, clean_ate, detail, _ = classify(res, None, None, args)
        clean_ok = obs in ("degraded", "recovered")  # no reference yet: finite and complete
        rows.append(_row("none (clean run)", name, "recovered", "recovered" if clean_ok else obs,
                         clean_ate, clean_ate, clean_ok, detail, res))
        _progress(len(rows), total, rows[-1])
        write_results(out, rows, args, omitted)
        n_frames = _frames(clean_dir)
        at = int(args.at * n_frames)
        for f in faults:
            fdir = work / name / _slug(f.name)
            try:
                copy_sequence(seq, fdir / "data", args.max_frames)
                inj = f.inject(fdir / "data", at)
            except NotFeasibleError as exc:
                omitted.append((f"{f.name} on {name}", f"not feasible: {exc.problem}"))
                total -= 1
                continue
            res = run_sequence(inj.data, fdir / "run", args, inj.args)
            obs, ate, detail, _ = classify(res, inj.culprit, clean_ate if clean_ok else None, args)
            detail = (f"{inj.note}; " if inj.note else "") + detail.replace(
                str(fdir / "data"), "<copy>")
            rows.append(_row(f.name, name, f.expected, obs, ate, clean_ate,
                             clean_ok and passes(f.expected, obs), detail, res))
            _progress(len(rows), total, rows[-1])
            write_results(out, rows, args, omitted)
            if not args.keep:
                shutil.rmtree(fdir, ignore_errors=True)
        if not args.keep:
            shutil.rmtree(work / name, ignore_errors=True)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return rows


def _row(fault_name: str, seq: str, expected: str, observed: str, ate: float | None,
         clean_ate: float | None, ok: bool, detail: str, res: RunResult) -> dict:
    return {"fault": fault_name, "sequence": seq, "expected": expected, "observed": observed,
            "ate_se3_m": ate, "clean_ate_se3_m": clean_ate, "pass": bool(ok), "detail": detail,
            "exit_code": res.rc, "wall_s": round(res.wall_s, 1)}


def _frames(root: Path) -> int:
    from avio.data.sequence import asl_mav0

    lines = (asl_mav0(root) / "cam0" / "data.csv").read_text().splitlines()
    return sum(1 for ln in lines if ln.strip() and not ln.startswith("#"))


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def _progress(i: int, total: int, row: dict) -> None:
    ate = "" if row["ate_se3_m"] is None else f", ATE {row['ate_se3_m']:.4f} m"
    print(f"[{i}/{total}] {row['sequence']}: {row['fault']}: {row['observed']}{ate} "
          f"({'pass' if row['pass'] else 'FAIL'}, {row['wall_s']:.0f} s)", file=sys.stderr,
          flush=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rows = run_matrix(args)
    failed = [r for r in rows if not r["pass"]]
    print(f"{len(rows) - len(failed)} of {len(rows)} rows pass; {Path(args.out) / 'faults.md'}",
          file=sys.stderr)
    return 1 if failed else 0


def cli() -> None:
    """Console entry point ``avio-fault-matrix``."""
    from avio.cli import run_main

    sys.exit(run_main(main))
