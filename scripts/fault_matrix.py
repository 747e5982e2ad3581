"""``avio-fault-matrix``: see avio/commands/fault_matrix.py (the program itself).

``python scripts/fault_matrix.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.fault_matrix import *  # noqa: F401,F403
from avio.commands.fault_matrix import cli

if __name__ == "__main__":
    cli()
