"""GTSAM window against the torch replica (``avio-compare``); see avio/commands/compare_solvers.py.

``python scripts/compare_solvers.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.compare_solvers import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
