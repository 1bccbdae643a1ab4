"""``python -m octscan``: the same as the ``octscan`` command."""

import sys

from octscan.cli import main

sys.exit(main())
