"""A scan as the controller knows it: its state, its path, its working data, its files."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from octscan.bridge import messages as msg
from octscan.controller.scan_outputs import REPORT_NONE
from octscan.errors import OctscanError
from octscan.scan.scan_path import ScanPath
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Sensing
from octscan.scan.stepper import ScanStepper
from octscan.states import FINAL_STATES as FINAL_STATES
from octscan.states import ScanState as ScanState


class RequestRefused(OctscanError):
    """A request that does not fit the controller's state (409) or names nothing known (404)."""

    def __init__(self, message: str, status_code: int = 409) -> None:
        super().__init__(message)
        self.status_code = status_code


@dataclass
class Scan:
    """One scan: its path, its state, its files."""

    id: str
    directory: Path
    path: ScanPath | None
    """None for a scan of an earlier run of the service, known by its files."""
    scenario: Scenario
    state: ScanState = ScanState.STARTING
    reason: str = ""
    started_at_s: float = field(default_factory=time.time)
    ended_at_s: float | None = None
    metrics: dict[str, Any] | None = None
    stepper: ScanStepper | None = None
    sensing: Sensing | None = None
    recorder: Any = None
    tracked: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    """(seq of the B-scan it used, timeline row) of each tracking step: the report's index into
    the recording, which holds the B-scans themselves."""
    dropped: int = 0
    """Messages the recorder could not take (its queue full)."""
    behind_reported_s: float = -1e9
    first_frame: msg.EndoscopeFrame | None = None
    camera_stale_since_s: float | None = None
    """Monotonic time the camera went stale (images mode: the robot holds), None while fresh."""
    penetration_mm: float = 0.0
    """The newest B-scan's penetration estimate (its contact arc)."""
    qp_holds: int = 0
    """Consecutive steps without a verified QP solution (``control.qp_hold_fault_steps``)."""
    begun_at_s: float | None = None
    """Monotonic time of the scan's begin (its metrics' wall time counts from it)."""
    final_steps: int = 0
    final_k: int = 0
    released: bool = False
    """The scan ended and its working data (B-scans, stepper, sensing) was let go: its files
    are its record, like a scan of an earlier run's."""
    pause_requested: bool = False
    pause_reason: str = ""
    """Why the scan holds, in words, when the service paused it (not the operator)."""
    abort_requested: bool = False
    report: str = REPORT_NONE
    """The report's state: pending (being written), written, failed, none (no step)."""
    files_ready: threading.Event | None = None
    """Set once the ended scan's recording is closed and its small files are written."""

    @property
    def live_path(self) -> ScanPath:
        """The path of a scan of this run (one of an earlier run has only its files)."""
        if self.path is None:
            raise RequestRefused(f"scan {self.id} is from an earlier run: only its files remain")
        return self.path

    def summary(self) -> dict[str, Any]:
        stepper = self.stepper
        metrics = self.metrics or {}
        return {
            "id": self.id,
            "state": self.state.value,
            "reason": self.reason,
            "started_at_s": self.started_at_s,
            "ended_at_s": self.ended_at_s,
            "path_points": int(len(self.path.axis_c0_mm)) if self.path is not None
            else int(metrics.get("path_points", 0)),
            "steps": stepper.steps if stepper is not None
            else self.final_steps or int(metrics.get("steps", 0)),
            "k": int(stepper.progress.k) if stepper is not None else self.final_k,
            "report": self.report,
        }  # fmt: skip


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers and non-finite floats as None (JSON).

    A numpy array becomes nested lists in one pass (:func:`_array_jsonable`): the overlay's whole
    path in pixels, every control step, element by element took a tenth of the controller's
    interpreter time.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.ndarray):
        return _array_jsonable(value)
    if isinstance(value, np.floating):
        return jsonable(float(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def _array_jsonable(a: np.ndarray) -> Any:
    """An array as nested lists of Python numbers (bools, ints), its non-finite floats None."""
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        out = a.astype(object)
        out[~np.isfinite(a)] = None
        return out.tolist()
    if a.dtype.kind in "biuf":
        return a.tolist()
    return [jsonable(v) for v in a.tolist()]
