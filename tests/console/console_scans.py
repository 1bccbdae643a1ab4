"""A module's demo between tests: its scan ended, its E-stop released (one copy for the modules).

Imported by name (pytest puts this folder on ``sys.path`` for its conftest and test modules).
"""

from __future__ import annotations

import time
import urllib.error
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tests.console.conftest import Demo


FINAL = ("done", "aborted", "fault", "stalled")
"""A scan's final states."""


def end_scan(demo: Demo) -> None:
    """Abort the scan unless it has ended already (a short scan may be done by now: 409)."""
    try:
        demo.post("api/scan/abort")
    except urllib.error.HTTPError as e:
        scan = demo.api("api/status")["scan"]
        if e.code != 409 or not scan or scan["state"] not in FINAL:
            raise


def settle(demo: Demo, timeout_s: float = 20.0) -> None:
    """No scan running and the E-stop released: how each test of a module's demo leaves it."""
    status = demo.api("api/status")
    if status["scan"] and status["scan"]["state"] not in FINAL:
        end_scan(demo)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = demo.api("api/status")
        if not status["scan"] or status["scan"]["state"] in FINAL:
            break
        time.sleep(0.1)
    if status["estop_engaged"]:
        demo.post("api/estop/reset")
