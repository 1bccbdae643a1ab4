"""What the commands share: exit codes, the heap freeze, the JSON line last on stdout."""

from __future__ import annotations

import gc
import json
import sys
from typing import Any

EXIT_USAGE = 2
EXIT_NOT_DONE = 1
"""A scan (or home) that ran but did not do its job: stalled, faulted, aborted."""
PROGRESS_EVERY_S = 1.0
"""How often ``scan --wait`` and ``home`` print their progress on stderr."""


def freeze_heap() -> None:
    """Keep the garbage collector's passes short during the control loop.

    Everything allocated so far (modules, the scenario) is moved out of its reach.
    """
    gc.collect()
    gc.freeze()


def print_json_last(data: dict[str, Any]) -> None:
    try:
        sys.stdout.write(json.dumps(data) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. piped into `head`: the reader is gone, nothing to report
        sys.stderr.close()
