"""Make ``python scripts/x.py`` work from a checkout: put the repo root on sys.path if needed."""

import importlib.util
import sys
from pathlib import Path

if importlib.util.find_spec("avio") is None:  # not installed: use the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
