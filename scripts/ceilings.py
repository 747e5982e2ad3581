"""Ceilings of Table 3 (``avio-ceilings``): avio/commands/ceilings.py.

``python scripts/ceilings.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.ceilings import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
