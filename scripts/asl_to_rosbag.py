"""``avio-asl-to-rosbag``: see avio/commands/asl_to_rosbag.py (the program itself).

``python scripts/asl_to_rosbag.py --help`` lists the options.
"""

import _bootstrap  # noqa: F401  (puts the checkout on sys.path; one BLAS thread)

from avio.commands.asl_to_rosbag import cli, main  # noqa: F401

if __name__ == "__main__":
    cli()
