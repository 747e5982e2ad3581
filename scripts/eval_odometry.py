"""``avio-eval``: see avio/commands/eval_odometry.py (the program itself).

``python scripts/eval_odometry.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.eval_odometry import *  # noqa: F401,F403
from avio.commands.eval_odometry import cli

if __name__ == "__main__":
    cli()
