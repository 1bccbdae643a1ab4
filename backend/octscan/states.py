"""The scan's state names: one source for the controller, the schemas, the console, the client.

The service's schemas carry them into its OpenAPI document, and so into the console's generated
types (frontend/src/generated/api.ts); the Python client (:mod:`octscan.client`) reads them here.

Plain Python only (no numpy): :mod:`octscan.client` imports it.
"""

from __future__ import annotations

from enum import StrEnum


class ScanState(StrEnum):
    """What a scan is doing; positioning and tracking are Algorithm 1's modes.

    The final states: done (the path), aborted (the operator), fault (a sensor, the bridge, the
    E-stop, a QP not solved), stalled (the path not done, the robot fine: no progress on k for
    ``control.stall_timeout_s``, or the step budget ``control.max_steps`` spent; the reason
    names what held it back; ``POST /api/home`` is the way back).
    """

    STARTING = "starting"
    POSITIONING = "positioning"
    TRACKING = "tracking"
    PAUSED = "paused"
    DONE = "done"
    ABORTED = "aborted"
    FAULT = "fault"
    STALLED = "stalled"


FINAL_STATES = frozenset({ScanState.DONE, ScanState.ABORTED, ScanState.FAULT, ScanState.STALLED})
"""A scan's final states: it ends in one of them and stays there."""

FINAL_STATE_ORDER: tuple[ScanState, ...] = tuple(s for s in ScanState if s in FINAL_STATES)
""":data:`FINAL_STATES` in the enum's order (a stable order for schemas and messages)."""
