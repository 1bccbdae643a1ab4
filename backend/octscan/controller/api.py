"""The controller's requests as JSON: what the web process may ask, and what it gets back.

:class:`ControllerApi` is the one place a request becomes a call on the runtime. The zenoh
server (:mod:`octscan.controller.server`) calls it for each signed query; a web process with
the controller in the same process (tests) calls it directly. Either way the answers are the
same JSON, and a refused request raises :class:`~octscan.controller.scans.RequestRefused` (its
HTTP status code goes with it) or :class:`~octscan.errors.ConfigError` (422).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from octscan.controller.runtime import ESTOP_REASON, ControllerRuntime
from octscan.controller.scans import FINAL_STATES, RequestRefused, Scan, ScanState, jsonable
from octscan.scan.scan_path import ScanPath

ESTOP_WAIT_S = 0.5
"""How long an E-stop request waits for the running scan's final state before it answers."""
ESTOP_RECENT_S = 2.0
"""A scan ended by the E-stop this long before the request counts as the one it ended: the web
process tells the bridge first, and the loop may see the bridge's E-stop (and end the scan)
before this request arrives."""


class LeaseMirror:
    """The control lease as the web process last said it (``lease`` requests, a few a second).

    Silent for longer than ``silent_after_s`` (the web process stopped, or its link): nobody
    holds it, and a running scan pauses.
    """

    def __init__(self, enable_timeout_s: float, silent_after_s: float) -> None:
        self.enable_timeout_s = enable_timeout_s
        self.silent_after_s = silent_after_s
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._enable_lost = False
        self._at = -1e9
        self._transit_s: float | None = None
        self.max_transit_s = 0.0
        """The longest an update took from the web process's send to here (its clock, ours)."""

    def update(self, holder: str | None, enable_lost: bool, sent_s: float | None = None) -> None:
        """The web process's word; ``sent_s``: its ``time.time()`` when it sent it."""
        with self._lock:
            self._holder, self._enable_lost, self._at = holder, enable_lost, time.monotonic()
            if sent_s is not None:
                self._transit_s = max(0.0, time.time() - sent_s)
                self.max_transit_s = max(self.max_transit_s, self._transit_s)

    def free_reason(self) -> str:
        """Why nobody holds the lease now, as a paused scan's event says it."""
        with self._lock:
            silence = time.monotonic() - self._at
            if silence <= self.silent_after_s or self._at < 0:
                return "no one holds the control lease"
            transit = (
                ""
                if self._transit_s is None
                else (f"; its last word took {self._transit_s:.2f} s to arrive")
            )
            return (
                f"no word from the web process for {silence:.2f} s (over "
                f"controller.lease_silent_after_s = {self.silent_after_s:g}){transit}"
            )

    def silent(self) -> bool:
        with self._lock:
            return time.monotonic() - self._at > self.silent_after_s

    def holder(self) -> str | None:
        with self._lock:
            return None if time.monotonic() - self._at > self.silent_after_s else self._holder

    def enable_lost(self) -> bool:
        with self._lock:
            return self._enable_lost


def scan_info(scan: Scan) -> dict[str, Any]:
    """A scan's summary with what the web process serves its files by."""
    ready = scan.files_ready
    return dict(jsonable(scan.summary())) | {
        "files_ready": ready is None or ready.is_set(),
        "directory": str(scan.directory),
        "metrics": scan.metrics,
    }


def _ended_by_estop(scan: Scan) -> bool:
    """Whether the scan ended in fault by an E-stop within ESTOP_RECENT_S.

    The same press, seen first from the bridge's status.
    """
    ended = scan.ended_at_s
    return (scan.state == ScanState.FAULT and scan.reason == ESTOP_REASON
            and ended is not None and time.time() - ended <= ESTOP_RECENT_S)  # fmt: skip


class ControllerApi:
    """The requests of one controller runtime, by name."""

    def __init__(self, runtime: ControllerRuntime, lease: LeaseMirror | None = None) -> None:
        self.runtime = runtime
        self.lease = lease
        self._ops: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
            "state": lambda _a: self.state(),
            "set_path": self._set_path,
            "path": lambda _a: {"path": self._path_json()},
            "start": lambda _a: {"scan": scan_info(runtime.start())},
            "pause": lambda _a: {"scan": scan_info(runtime.pause())},
            "resume": lambda _a: {"scan": scan_info(runtime.resume())},
            "abort": lambda _a: {"scan": scan_info(runtime.abort())},
            "home": lambda _a: {"home": runtime.home().info()},
            "estop": self._estop,
            "estop_reset": self._estop_reset,
            "ack": lambda a: runtime.acknowledge(str(a.get("operator", ""))),
            "lease": self._lease,
            "lease_lost": self._lease_lost,
            "event": self._event,
            "scans": lambda _a: {"scans": [scan_info(s) for s in runtime.scans()]},
            "scan": lambda a: {"scan": scan_info(runtime.scan(str(a["id"])))},
            "events": lambda a: {"events": runtime.events_since(int(a.get("since", 0)))},
        }

    @property
    def ops(self) -> tuple[str, ...]:
        return tuple(self._ops)

    def handle(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        """The answer to one request (RequestRefused, ConfigError when refused)."""
        handler = self._ops.get(op)
        if handler is None:
            raise RequestRefused(f"unknown request {op!r}", 404)
        try:
            return handler(args)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, RequestRefused):
                raise
            raise RequestRefused(f"{op}: malformed request ({exc!r})", 422) from exc

    def _lease_lost(self, args: dict[str, Any]) -> dict[str, Any]:
        self.runtime.lease_lost(str(args["reason"]))
        return {}

    def _event(self, args: dict[str, Any]) -> dict[str, Any]:
        self.runtime.event(str(args["kind"]), str(args["text"]))
        return {}

    def state(self) -> dict[str, Any]:
        """Everything the web process shows without asking: published a few times a second."""
        r = self.runtime
        active = r.active()
        path = r.current_path()
        return dict(jsonable({
            "time_s": time.time(),
            "bridge": r.bridge_state(),
            "scan": None if active is None else scan_info(active),
            "path_set": path is not None,
            "path_points": None if path is None else len(path.axis_c0_mm),
            "loop_hz": r.loop_rate_hz(),
            "estop_engaged": r.estop_engaged(),
            "fault_latched": r.latched(),
            "home": r.home_info(),
            "streams": r.stream_stats(),
            "events_n": r.events[-1]["n"] if r.events else 0,
            "lease_silent": None if self.lease is None else self.lease.silent(),
        }))  # fmt: skip

    def _path_json(self) -> dict[str, Any] | None:
        path = self.runtime.current_path()
        return None if path is None else path.to_json()

    def _set_path(self, args: dict[str, Any]) -> dict[str, Any]:
        path = ScanPath.from_json(dict(args["path"]))
        options = [str(o) for o in args.get("options") or []]
        self.runtime.set_path(path, options)
        return {"path": path.to_json()}

    def _estop(self, args: dict[str, Any]) -> dict[str, Any]:
        """Engage, then wait (briefly) for the loop to end the running scan: the answer says it."""
        r = self.runtime
        scan = r.active()
        if scan is not None and scan.state in FINAL_STATES and not _ended_by_estop(scan):
            scan = None  # it had ended before: no scan was running (the answer says null)
        r.estop(str(args.get("reason") or "E-stop pressed by the operator"))
        deadline = time.monotonic() + ESTOP_WAIT_S
        while scan is not None and scan.state not in FINAL_STATES:
            if time.monotonic() >= deadline:
                break
            time.sleep(0.002)
        return {"estop_engaged": True, "scan": None if scan is None else scan_info(scan)}

    def _estop_reset(self, _args: dict[str, Any]) -> dict[str, Any]:
        self.runtime.estop_reset()
        return {"estop_engaged": self.runtime.estop_engaged()}

    def _lease(self, args: dict[str, Any]) -> dict[str, Any]:
        if self.lease is not None:
            holder = args.get("holder")
            sent = args.get("sent_s")
            self.lease.update(None if holder is None else str(holder),
                              bool(args.get("enable_lost", False)),
                              None if sent is None else float(sent))  # fmt: skip
        return {}
