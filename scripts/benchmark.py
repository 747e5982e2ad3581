"""Speed of every stage, and with ``--suite quick|full --out DIR`` the benchmark suite
(``avio-bench``); see avio/commands/benchmark.py.

``python scripts/benchmark.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.benchmark import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
