"""Front-end quality against ground truth (``avio-eval-frontend``): avio/commands/eval_frontend.py.

``python scripts/eval_frontend.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.eval_frontend import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
