"""The command-line programs: each module parses arguments, builds a config, calls avio.

Every module here has ``main(argv: list[str] | None = None) -> int`` (the exit code) and
``cli()``, the console entry point that ``pip install`` puts on the PATH
(``[project.scripts]`` in pyproject.toml). ``scripts/<name>.py`` are thin wrappers around the
same ``main``, so ``python scripts/<name>.py ...`` and ``avio-<name> ...`` behave alike.

- ``avio-pretrain``: ``scripts/pretrain.py``, :mod:`avio.commands.pretrain`
- ``avio-eval-frontend``: ``scripts/eval_frontend.py``, :mod:`avio.commands.eval_frontend`
- ``avio-synth``: ``scripts/make_synthetic.py``, :mod:`avio.commands.make_synthetic`
- ``avio-compare``: ``scripts/compare_solvers.py``, :mod:`avio.commands.compare_solvers`
- ``avio-bench``: ``scripts/benchmark.py``, :mod:`avio.commands.benchmark`
- ``avio-run``: ``scripts/run_sequence.py``, :mod:`avio.commands.run_sequence`
- ``avio-eval``: ``scripts/eval_odometry.py``, :mod:`avio.commands.eval_odometry`

Conventions shared by all commands are in :mod:`avio.cli` and docs/conventions.md.
"""

import os

# GTSAM's threads and OpenBLAS's fight over few cores (see scripts/_bootstrap.py): one BLAS
# thread, set before numpy loads. ``avio/__init__.py`` imports nothing, so this comes first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
