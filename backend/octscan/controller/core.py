"""What the controller's parts share: its state, and the few methods one part asks of another.

:class:`~octscan.controller.runtime.ControllerRuntime` is assembled from parts, one file per
concern: the supervisor (:mod:`~octscan.controller.supervisor`: watchdog, latches, E-stop,
lease, holds, retraction), the telemetry (:mod:`~octscan.controller.telemetry`), the scan
lifecycle (:mod:`~octscan.controller.lifecycle`) and the loop itself
(:mod:`~octscan.controller.runtime`). Each part is a class over this one, which declares the
attributes they all read and the methods they call across (defined by the part that owns them).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Protocol

from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.config import Config
from octscan.controller.bridge_watch import BridgeWatch
from octscan.controller.scan_outputs import OutputWriter
from octscan.controller.scans import Scan, ScanState
from octscan.controller.streams import Latest
from octscan.perception.joint_history import JointHistory
from octscan.scan.reconfigure_planner import WorkerPlanner
from octscan.scan.scan_path import ScanPath
from octscan.scan.scenario import Scenario


class LeaseView(Protocol):
    """Who may move the robot, as the controller enforces it (the web process decides)."""

    enable_timeout_s: float

    def holder(self) -> str | None: ...

    def enable_lost(self) -> bool: ...

    def free_reason(self) -> str:
        """Why :meth:`holder` is None (a paused scan's event)."""
        ...


class ControllerCore:
    """The controller's shared state (set by ControllerRuntime.__init__)."""

    config: Config
    base: Scenario
    recordings_dir: Path
    joints: JointHistory
    telemetry: Latest[dict[str, Any]]
    overlay: Latest[dict[str, Any]]
    events: list[dict[str, Any]]
    lease: LeaseView
    client: BridgeClient
    watch: BridgeWatch
    outputs: OutputWriter
    reconfigure_planner: WorkerPlanner
    _lock: threading.RLock
    _along_lock: threading.Lock
    _scans: dict[str, Scan]
    _active: Scan | None
    _path: ScanPath | None
    _path_base: Scenario
    _latched: dict[str, Any] | None
    _lost_since_start: threading.Event
    _estop_engaged: bool
    _bridge_alive: bool
    _latest_bscan: msg.BScan | None
    _loop_times: list[float]

    # -- across the parts (each defined by the part named) -------------------------------------
    def event(self, kind: str, text: str) -> None:  # runtime
        raise NotImplementedError

    def _wait_period(self) -> None:  # runtime
        raise NotImplementedError

    def _finish(self, scan: Scan, state: ScanState, reason: str) -> None:  # lifecycle
        raise NotImplementedError

    def _publish(self, scan: Scan, row: dict[str, Any] | None, still: str | None = None) -> None:
        raise NotImplementedError  # telemetry

    def bridge_state(self) -> dict[str, Any]:  # supervisor
        raise NotImplementedError

    def bridge_lost(self) -> bool:  # supervisor
        raise NotImplementedError

    def bridge_latched(self) -> list[str]:  # supervisor
        raise NotImplementedError

    def latched(self) -> dict[str, Any] | None:  # supervisor
        raise NotImplementedError

    def estop_engaged(self) -> bool:  # supervisor
        raise NotImplementedError

    def loop_rate_hz(self) -> float:  # telemetry
        raise NotImplementedError

    def _recording_behind(self, scan: Scan) -> None:  # runtime
        raise NotImplementedError

    def homing(self) -> bool:  # home
        raise NotImplementedError

    def home_info(self) -> dict[str, Any] | None:  # home
        raise NotImplementedError

    def stop_home(self, reason: str) -> None:  # home
        raise NotImplementedError
