"""``avio-run``: see avio/commands/run_sequence.py (the program itself).

``python scripts/run_sequence.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.run_sequence import *  # noqa: F401,F403
from avio.commands.run_sequence import cli

if __name__ == "__main__":
    cli()
