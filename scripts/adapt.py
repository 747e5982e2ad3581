"""``avio-adapt``: see avio/commands/adapt.py (the program itself).

``python scripts/adapt.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.adapt import *  # noqa: F401,F403
from avio.commands.adapt import cli

if __name__ == "__main__":
    cli()
