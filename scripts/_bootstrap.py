"""Make ``python scripts/x.py`` work from a checkout: put the repo root on sys.path if needed."""

import importlib.util
import os
import sys
from pathlib import Path

# GTSAM's own threads and OpenBLAS's fight over 2 cores: after a GTSAM solve, threaded numpy
# matrix products run 50-100x slower. One BLAS thread avoids it (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

if importlib.util.find_spec("avio") is None:  # not installed: use the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
