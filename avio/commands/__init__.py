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
- ``avio-run`` and ``avio-eval``: ``scripts/run_sequence.py`` and ``scripts/eval_odometry.py``,
  still in the scripts (to move, see below)

Plan for the last two (owned by the VIO work): move the script's body here as
``avio/commands/run_sequence.py`` / ``eval_odometry.py`` with ``main(argv)`` and ``cli()``,
leave ``scripts/run_sequence.py`` as the three-line wrapper the others are, add ``--config
FILE`` with :func:`avio.config_io.load_config` (``configs/run_default.yaml``,
``configs/eval/odometry_*.yaml``: keys are the options' names with underscores, tracking options
under ``tracking:`` as :class:`avio.vio.visual_odometry.VoConfig` fields), and add the two
entry points to ``[project.scripts]``. The README's Quick start keeps ``python
scripts/run_sequence.py``.

Conventions shared by all commands are in :mod:`avio.cli` and docs/conventions.md.
"""

import os

# GTSAM's threads and OpenBLAS's fight over few cores (see scripts/_bootstrap.py): one BLAS
# thread, set before numpy loads. ``avio/__init__.py`` imports nothing, so this comes first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
