"""``python -m octscan.cli``: the ``octscan`` command."""

import sys

from octscan.cli import main

sys.exit(main())
