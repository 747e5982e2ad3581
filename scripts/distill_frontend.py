"""Distil the correspondence predictor into a narrower one (``avio-distill``); see
avio/commands/distill.py. ``python scripts/distill_frontend.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.distill import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
