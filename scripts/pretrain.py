"""Pre-train the visual front end (``avio-pretrain``); see avio/commands/pretrain.py.

``python scripts/pretrain.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.pretrain import cli, main, parse_args  # noqa: F401

if __name__ == "__main__":
    cli()
