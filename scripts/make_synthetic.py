"""Render a synthetic ASL sequence (``avio-synth``); see avio/commands/make_synthetic.py.

``python scripts/make_synthetic.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.make_synthetic import cli, main, parse_args  # noqa: F401

if __name__ == "__main__":
    cli()
