#!/usr/bin/env bash
# The checks and timings a GPU machine reports for the --device cuda path, in under 10 minutes.
#
#   scripts/device_check.sh [OUT]              # on a machine with CUDA (default OUT: outputs/device_check)
#   scripts/device_check.sh OUT --cpu-dry-run  # the same steps on the CPU with tiny sizes (plumbing)
#
# Writes OUT/device_check.log (every command and its output), OUT/summary.json and
# OUT/summary.md (one row per step: ok / failed rc / skipped, seconds, note). Each step has its
# own timeout; a failing step is logged and the script goes on. Exit code 0 unless a step failed.
#
# The GPU machine has its own Python (3.12) and a CUDA build of torch, but maybe not gtsam, evo,
# onnxruntime or opencv, and no internet. Wheels travel as a folder: on a machine with the
# registry, `pip download --only-binary=:all: --python-version 3.12 --platform
# manylinux2014_x86_64 -d wheels gtsam opencv-python-headless evo onnxruntime onnx ...` (the
# project's dependencies, pyproject.toml, minus torch); copy `wheels/` beside the checkout and
# this script installs them with `pip install --no-index --find-links wheels --target
# OUT/site wheels/*.whl` and puts OUT/site on PYTHONPATH (AVIO_WHEELS names another folder).
# The checkout itself runs from PYTHONPATH, without `pip install`. The C++ extension avio._cpp
# is built for one Python: without a build for this one, the learned front end uses the torch
# correlation (the log says which path ran) and the steps that need the GTSAM factors fail
# with a logged error; build it there with `pip install --no-index --no-build-isolation
# --find-links wheels -e .` (needs pybind11, cmeel-eigen, scikit-build-core wheels and cmake).
set -uo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)

OUT=outputs/device_check
DRY=0
for arg in "$@"; do
  case "$arg" in
    --cpu-dry-run) DRY=1 ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    *) OUT=$arg ;;
  esac
done
[ "${AVIO_DEVICE_CHECK_DRY:-0}" = 1 ] && DRY=1
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
LOG=$OUT/device_check.log
ROWS=$OUT/steps.tsv
: > "$LOG"
: > "$ROWS"
PY=${PYTHON:-python3}
WHEELS=${AVIO_WHEELS:-$REPO/wheels}

if [ "$DRY" = 1 ]; then
  DEV=cpu; FRAMES=40; WINDOWS=3; EPOCH_FRAMES=60; PRE_STEPS=2; SECONDS_SYN=3
else
  DEV=cuda; FRAMES=""; WINDOWS=20; EPOCH_FRAMES=300; PRE_STEPS=20; SECONDS_SYN=6
fi
MH01=../shared/data/euroc/MH_01_easy_frames_100-699

log() { echo "$*" | tee -a "$LOG"; }

# step NAME TIMEOUT_S NOTE -- COMMAND...: run it under `timeout`, log it, record a row.
step() {
  local name=$1 limit=$2 note=$3
  shift 4
  log ""
  log "=== $name (timeout ${limit}s): $*"
  local t0 rc
  t0=$(date +%s.%N)
  timeout --kill-after=10 "$limit" "$@" >> "$LOG" 2>&1
  rc=$?
  local dt
  dt=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
  local status=ok
  if [ "$rc" = 124 ] || [ "$rc" = 137 ]; then status="timeout"; elif [ "$rc" != 0 ]; then status="failed rc=$rc"; fi
  log "=== $name: $status after ${dt}s"
  printf '%s\t%s\t%s\t%s\n' "$name" "$status" "$dt" "$note" >> "$ROWS"
}

skip() {  # skip NAME WHY
  log ""
  log "=== $1: skipped ($2)"
  printf '%s\t%s\t%s\t%s\n' "$1" "skipped" "0" "$2" >> "$ROWS"
}

log "avio device check: device $DEV$([ "$DRY" = 1 ] && echo ' (CPU dry run: tiny sizes)'), out $OUT"
log "commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), $(date -u +%Y-%m-%dT%H:%M:%SZ)"

# wheels, then the checkout on PYTHONPATH (installed or not, the checkout's avio runs)
if compgen -G "$WHEELS/*.whl" > /dev/null; then
  step wheels 300 "pip install --no-index --target" -- \
    "$PY" -m pip install --no-index --find-links "$WHEELS" --target "$OUT/site" "$WHEELS"/*.whl
  export PYTHONPATH="$REPO:$OUT/site${PYTHONPATH:+:$PYTHONPATH}"
else
  skip wheels "no wheels folder at $WHEELS: the Python's own packages are used"
  export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
fi
export OPENBLAS_NUM_THREADS=1

if command -v nvidia-smi > /dev/null; then
  step nvidia-smi 30 "the GPU" -- nvidia-smi
else
  skip nvidia-smi "nvidia-smi not found"
fi
step versions 60 "python, torch, CUDA, which correlation runs" -- "$PY" - "$DEV" <<'EOF'
import importlib, sys
import torch
dev = sys.argv[1]
print("python", sys.version.split()[0], "| torch", torch.__version__, "| CUDA build",
      torch.version.cuda, "| cuda available", torch.cuda.is_available())
if torch.cuda.is_available():
    print("GPU", torch.cuda.get_device_name(0), "| bf16 supported", torch.cuda.is_bf16_supported())
for mod in ("gtsam", "cv2", "onnxruntime", "evo", "avio._cpp"):
    try:
        importlib.import_module(mod)
        print(f"{mod}: importable")
    except ImportError as exc:
        print(f"{mod}: MISSING ({exc})")
from avio.frontend.precision import resolve_precision
from avio.learning.correspondence import correlation_path
print(f"on {dev}: correlation path {correlation_path(dev)}, precision auto ->",
      resolve_precision("auto", dev))
EOF

MARK=()
[ "$DRY" = 1 ] && MARK=(-m "not slow")  # the dry run leaves out the end-to-end tracking test
step tests 240 "device-parametrised tests (cuda skips only without CUDA)" -- \
  "$PY" -m pytest -q -x -rs tests/test_devices.py "${MARK[@]}"

step default_torch_backend 150 "built-in default sequence, --backend torch" -- \
  "$PY" scripts/run_sequence.py --backend torch --device "$DEV" --no-plot --no-progress \
  --threads 2 --out "$OUT/default_torch" ${FRAMES:+--max-frames $FRAMES}

if [ -d "$MH01" ]; then
  step mh01 180 "MH_01 (${FRAMES:-600} frames), GTSAM window" -- \
    "$PY" scripts/run_sequence.py --data "$MH01" --device "$DEV" --no-plot --no-progress \
    --threads 2 --out "$OUT/mh01" ${FRAMES:+--max-frames $FRAMES}
else
  skip mh01 "$MH01 not found"
fi

# one learning epoch: the smallest adaptation (the cpu preset, one epoch, no gate) on the
# built-in default sequence, and a few pre-training steps on a short rendered sequence
DEFAULT_SEQ=$("$PY" -c "from avio.data.default_sequence import ensure_default_sequence as e; print(e()[0])" 2>> "$LOG")
if [ -n "$DEFAULT_SEQ" ]; then
  step adapt_epoch 150 "1 adaptation epoch, $EPOCH_FRAMES frames, no gate" -- \
    "$PY" scripts/adapt.py --data "$DEFAULT_SEQ" --out "$OUT/adapt" --epochs 1 --no-gate \
    --max-frames "$EPOCH_FRAMES" --device "$DEV" --threads 2 --no-progress
else
  skip adapt_epoch "the default sequence could not be rendered (see the log)"
fi
step synth_pretrain_data 120 "${SECONDS_SYN}s synthetic sequence with depth" -- \
  "$PY" scripts/make_synthetic.py --out "$OUT/synth" --seconds "$SECONDS_SYN" --width 376 \
  --height 240 --no-progress --overwrite
step pretrain_steps 120 "$PRE_STEPS pre-training steps (preset cpu)" -- \
  "$PY" scripts/pretrain.py --data "$OUT/synth" --out "$OUT/pretrain" --steps "$PRE_STEPS" \
  --clip-len 3 --crop 256 160 --checkpoint-every "$PRE_STEPS" --no-resume --device "$DEV" \
  --json "$OUT/pretrain.json"

step solver_timings 120 "GTSAM vs torch window, $WINDOWS synthetic windows (float64)" -- \
  "$PY" scripts/compare_solvers.py --synthetic --windows "$WINDOWS" --device "$DEV" \
  --json "$OUT/solvers.json"

# summary.json / summary.md: the steps, and the numbers the runs wrote
"$PY" - "$OUT" "$DEV" "$DRY" <<'EOF' 2>> "$LOG"
import json, sys
from pathlib import Path
out, dev, dry = Path(sys.argv[1]), sys.argv[2], sys.argv[3] == "1"
steps = [dict(zip(("step", "status", "seconds", "note"), ln.split("\t")))
         for ln in (out / "steps.tsv").read_text().splitlines() if ln]
def read(p):
    try:
        return json.loads((out / p).read_text())
    except (OSError, ValueError):
        return None
runs = {}
for name in ("default_torch", "mh01"):
    s = read(f"{name}/summary.json")
    if s:
        runs[name] = {k: s.get(k) for k in ("device", "backend", "precision", "encoder_runtime",
                                            "fps", "ate_rmse_se3_m")}
        runs[name]["frames"] = s["tracking"]["frames"]
solvers = read("solvers.json")
doc = {"device": dev, "cpu_dry_run": dry, "steps": steps, "runs": runs,
       "solvers": None if solvers is None else {k: v for k, v in solvers.items()
                                                if "ms" in k or "diff" in k},
       "pretrain": read("pretrain.json")}
(out / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
md = [f"# avio device check ({dev}{', CPU dry run' if dry else ''})", "",
      "| step | status | s | note |", "|---|---|---|---|"]
md += [f"| {s['step']} | {s['status']} | {s['seconds']} | {s['note']} |" for s in steps]
for name, r in runs.items():
    md.append(f"\n{name}: {r['frames']} frames at {r['fps']:.1f} frames/s, ATE SE(3) "
              f"{r['ate_rmse_se3_m']}, device {r['device']}, {r['backend']} window, "
              f"precision {r['precision']}, encoder {r['encoder_runtime']}")
if doc["solvers"]:
    md.append("\nsolvers: " + ", ".join(f"{k} {v:.4g}" for k, v in doc["solvers"].items()
                                        if isinstance(v, (int, float))))
(out / "summary.md").write_text("\n".join(md) + "\n")
EOF
cat "$OUT/summary.md" >> "$LOG" 2>/dev/null
cat "$OUT/summary.md" 2>/dev/null
! grep -q -P '\t(failed|timeout)' "$ROWS"
