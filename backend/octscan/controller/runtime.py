"""The controller's running core: one bridge, one control loop thread, the scans it records.

:class:`ControllerRuntime` owns the bridge client (real time, images subscribed), the control loop
thread and the scans. Requests (from the web process, as zenoh queries:
:mod:`octscan.controller.server`) only call its methods, which validate, set a request under a
lock and return; every motion happens on the loop thread, at the sensor rate: each step of a
running scan is one :class:`~octscan.scan.stepper.ScanStepper` step on the live robot
(:mod:`octscan.controller.live`), whose command waits for the next B-scan. While no scan runs, or
a scan is paused, the loop holds the robot where it is and keeps publishing the state.

The bridge may come and go: the loop watches its liveliness and heartbeat, says so in the
status, fails a running scan (the bridge's own watchdog holds the robot) and goes on.

Nothing heavy runs in this process: no path check, no report, no PNG, no HTTP. The report is
rendered by a worker process (:mod:`octscan.controller.scan_outputs`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import zenoh

from octscan.bridge import keys
from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import session_settings
from octscan.config import Config
from octscan.control.algorithm1 import Mode
from octscan.controller.bridge_watch import BridgeWatch
from octscan.controller.core import LeaseView
from octscan.controller.home import HOME_MOVING, Home, HomePart
from octscan.controller.lifecycle import LifecyclePart, _reads
from octscan.controller.live import BridgeLost, SensorStale, StopNow
from octscan.controller.recording import RecordingError
from octscan.controller.scan_outputs import OutputWriter
from octscan.controller.scans import FINAL_STATES, Scan, ScanState, jsonable
from octscan.controller.streams import Latest
from octscan.controller.supervisor import SupervisorPart
from octscan.controller.telemetry import TelemetryPart
from octscan.heap import return_freed_memory
from octscan.perception.joint_history import JointHistory
from octscan.realtime import RealtimeThreads, raise_thread_priority
from octscan.scan.reconfigure_planner import WorkerPlanner
from octscan.scan.scan_path import ScanPath
from octscan.scan.scenario import Scenario, build_scenario

ESTOP_REASON = "E-stop engaged"
"""A scan the E-stop ended says this (its reason; the E-stop request's answer looks for it)."""


class NoLease:
    """Nobody holds the lease (a controller no web process told otherwise)."""

    def __init__(self, enable_timeout_s: float) -> None:
        self.enable_timeout_s = enable_timeout_s

    def holder(self) -> str | None:
        return None

    def enable_lost(self) -> bool:
        return False

    def free_reason(self) -> str:
        return "no one holds the control lease"


class ControllerRuntime(SupervisorPart, TelemetryPart, LifecyclePart, HomePart):
    """The bridge client, the control loop thread and the scans of one ``octscan controller``."""

    def __init__(
        self,
        config: Config,
        recordings_dir: Path,
        lease: LeaseView | None = None,
        session: zenoh.Session | None = None,
        realtime: bool = False,
    ) -> None:
        """The runtime, its loop thread started.

        ``realtime``: every thread of this process at a real-time priority where allowed, the
        loop and the B-scans' and joint states' delivery above the rest (``octscan
        controller``, a process of its own; not a runtime inside another process, a test's).

        ``lease``: who may move the robot, as the web process decides it (a mirror of it in a
        controller process of its own, :mod:`octscan.controller.server`); by default nobody
        holds it. ``session``: the zenoh session to use (default: one connecting to the bridge).
        """
        self.config = config
        self.base = build_scenario(config)
        self.recordings_dir = Path(recordings_dir)
        self.recordings_dir.mkdir(parents=True, exist_ok=True)
        self.joints = JointHistory()
        self.telemetry: Latest[dict[str, Any]] = Latest()
        """The control rate's state: mode, contact, eta, errors, q, Delta q, QP, loop rate."""
        self.overlay: Latest[dict[str, Any]] = Latest()
        """What the endoscope view draws over the frame: the desired path, the probe estimate."""
        self.events: list[dict[str, Any]] = []
        self._event_n = 0
        self._last_seq: dict[str, int] = {}
        self.seq_gaps: dict[str, int] = {}
        """Messages missing per bridge stream, by the source's seq (a restarted source's seq
        going back is a new start, not a gap)."""
        self.lease = lease if lease is not None else NoLease(config.service.auth.enable_timeout_s)
        """Who may move the robot; a running scan pauses without its holder."""
        self._along_lock = threading.Lock()
        self._estop_engaged = False
        self._lock = threading.RLock()
        self._scans: dict[str, Scan] = {}
        self._active: Scan | None = None
        self._path: ScanPath | None = None
        self._path_base: Scenario = self.base
        """The scenario the next scan runs with: the service's, with the path's options."""
        self._recorder_lock = threading.Lock()
        self._latest_bscan: msg.BScan | None = None
        self._loop_times: list[float] = []
        self._stop = threading.Event()
        self._bridge_alive = False
        self.event_listeners: list[Callable[[dict[str, Any]], None]] = []
        """Called with each event as it is logged (the zenoh server's queue: never blocks)."""
        self.state_changed = threading.Event()
        """Set when a scan's state changes (the zenoh server publishes the state at once)."""
        self.client = BridgeClient(
            session_settings(config, "backend"),
            robot=config.bridge.robot_id,
            heartbeat_period_s=config.bridge.heartbeat_period_s,
            subscribe_images=True,
            session=session,
            on_joint_state=lambda s: self.joints.add(s.header.stamp_ns, s.position),
            tap=self._tap,
            urgent=realtime,
        )
        self.realtime = realtime
        self.loop_priority = "as started"
        """What the loop thread's scheduling got (octscan.realtime)."""
        self.realtime_threads = RealtimeThreads() if realtime else None
        """Every thread of this process at a real-time priority, as they appear (the zenoh
        server's state thread calls it): :class:`octscan.realtime.RealtimeThreads`."""
        self._home: Home | None = None
        """The last motion home (``POST /api/home``), None before the first."""
        self._latched: dict[str, Any] | None = None
        """The service's own latched fault (the bridge lost mid-scan): no scan starts until an
        operator acknowledges it (POST /api/fault/ack)."""
        self._lost_since_start = threading.Event()
        """The watchdog declared the bridge lost since the running scan started: however brief,
        the scan ends in fault (what the event log says and what the scan does agree)."""
        self.watch = BridgeWatch(
            self.client.session, config.bridge.robot_id,
            config.service.bridge_lost_after_s, self._on_bridge_watch,
        )  # fmt: skip
        self.outputs = OutputWriter(
            config.service.report_timeout_s, self.event, on_freed=return_freed_memory
        )
        """Writes ended scans' files; their reports in a worker process (never on the loop)."""
        self.reconfigure_planner = WorkerPlanner(
            config.service.reconfigure_plan_budget_s,
            on_error=lambda text: self.event("reconfigure", text),
        )
        """The lift-and-reconfigure's searches (scan/reconfigure_planner.py): a worker process
        started at the first search; the loop holds the robot and polls meanwhile."""
        self._load_finished_scans()
        self._thread = threading.Thread(target=self._loop, name="octscan-control", daemon=True)
        self._thread.start()

    # -- the bridge -----------------------------------------------------------------------------
    def _tap(self, suffix: str, message: Any, payload: bytes) -> None:
        """Every message from the bridge: kept for the report, written to the recording.

        The recording gets the bytes as they came (a newer protocol minor's fields included).
        """
        if suffix == keys.OCT_BSCAN:
            self._latest_bscan = message
        seq = int(message.header.seq)
        last = self._last_seq.get(suffix)
        self._last_seq[suffix] = seq
        if last is not None and seq > last + 1:
            # Messages the source numbered but that never came (dropped on the way): counted,
            # and written as an event into the running scan's recording.
            missing = seq - last - 1
            self.seq_gaps[suffix] = self.seq_gaps.get(suffix, 0) + missing
            self.event("gap", f"{suffix}: {missing} message(s) missing (seq {last} -> {seq})")
        scan = self._active
        if scan is not None and scan.first_frame is None and suffix == keys.CAMERA_FRAME:
            scan.first_frame = message  # the report's background: the first frame of the scan
        recorder = None if scan is None else scan.recorder
        if recorder is None or scan is None or scan.state in FINAL_STATES:
            return
        header = message.header
        try:
            ok = recorder.put_bridge(
                f"/{suffix}", message.MSG, payload,
                log_time_ns=time.time_ns(), publish_time_ns=header.stamp_ns, sequence=header.seq,
            )  # fmt: skip
            if not ok:
                self._recording_behind(scan)
        except RecordingError:
            pass  # the scan ended between the check and the put: nothing is lost, it was over

    def _recording_behind(self, scan: Scan) -> None:
        """The recorder's queue is full: say so (at most once a second), count the drop."""
        scan.dropped += 1
        now = time.monotonic()
        if now - scan.behind_reported_s >= 1.0:
            scan.behind_reported_s = now
            self.event("error", f"recording fell behind: {scan.dropped} messages dropped so far")

    def event(self, kind: str, text: str) -> None:
        with self._lock:
            self._event_n += 1
            entry = {"n": self._event_n, "time_s": time.time(), "kind": kind, "text": text}
            self.events.append(entry)
            del self.events[:-200]
            scan = self._active
        for listener in self.event_listeners:
            listener(entry)
        self.state_changed.set()  # every event is published at once, with the state
        recorder = None if scan is None else scan.recorder
        if recorder is not None:
            try:
                recorder.put_json("/events", entry, time.time_ns())
            except RecordingError:
                pass  # the scan's recording has just been closed

    # -- reads ----------------------------------------------------------------------------------
    def stream_stats(self) -> dict[str, dict[str, Any]]:
        """Each bridge stream's counts, rate [Hz] and age [s] (None before the first)."""
        return {
            name: jsonable(asdict(stats) | {"seq_gaps": self.seq_gaps.get(name, 0)})
            for name, stats in self.client.stream_stats().items()
        }

    def events_since(self, n: int) -> list[dict[str, Any]]:
        with self._lock:
            return [e for e in self.events if e["n"] > n]

    # -- the loop thread ------------------------------------------------------------------------
    def _loop(self) -> None:
        if self.realtime:
            # The loop runs a few ms per period and must get them at once: a thread of a
            # normal priority is preempted mid-step (its QP solve holding Python's lock) by
            # whatever else wants the cores, a browser's renderer.
            self.loop_priority = raise_thread_priority()
        while not self._stop.is_set():
            try:
                self._tick()
            except Exception as exc:  # the loop survives anything; a scan fails with the reason
                self._fail_active(f"control loop error: {exc!r}")
                time.sleep(0.05)

    def _tick(self) -> None:
        alive = self.bridge_state()["alive"]
        if alive != self._bridge_alive:
            self._bridge_alive = alive
            if alive:
                self.event("bridge", "bridge connected")
            elif self.watch.alive():  # a lost heartbeat is told by the watchdog, at once
                self.event("bridge", "bridge lost: its liveliness token vanished")
        scan = self._active
        if scan is None or scan.state in FINAL_STATES:
            home = self._home
            if home is not None and home.state in HOME_MOVING:
                self._home_tick(home)  # waits for the period itself
                self._publish_idle(alive)
                return
            self._idle_tick(alive)
            return
        if not alive or self._lost_since_start.is_set():
            self._bridge_lost_mid_scan(scan)
            return
        if bridge_faults := self.bridge_latched():
            self._finish(scan, ScanState.FAULT,
                         f"the bridge latched a fault: {', '.join(bridge_faults)}")  # fmt: skip
            return
        if self.estop_engaged():
            self._finish(scan, ScanState.FAULT, ESTOP_REASON)
            return
        if scan.abort_requested:
            self._finish(scan, ScanState.ABORTED, "aborted by the operator")
            return
        if scan.stepper is None:
            self._begin(scan)
            return
        if not scan.pause_requested and scan.stepper is not None:
            if self.lease.holder() is None:
                self.lease_lost(self.lease.free_reason())
            elif self.lease.enable_lost():
                timeout = self.lease.enable_timeout_s
                self.lease_lost(f"the console's enable signal stopped for over {timeout:g} s")
        if scan.pause_requested:
            self._hold_tick(scan)
            return
        if self._camera_stale(scan):
            return
        self._step(scan)

    def _wait_period(self) -> None:
        bscans = self.client.bscans
        latest = None if bscans is None else bscans.latest()
        seq = -1 if latest is None else latest.header.seq
        if (
            bscans is None
            or bscans.wait_for_seq(seq + 1, 2.0 / self.config.twin.oct_rate_hz) is None
        ):
            time.sleep(1.0 / self.config.twin.oct_rate_hz)

    def _idle_tick(self, alive: bool) -> None:
        self._wait_period()
        self._publish_idle(alive)

    def _hold_tick(self, scan: Scan) -> None:
        """Paused: keep commanding where the scan stopped (no watchdog hold, no drift)."""
        stepper = scan.stepper
        if stepper is not None:
            self.client.send_joint_command(scan.scenario.mapping.to_joints(stepper.q_cmd))
        if stepper is not None:
            stepper.stall.restart()  # a pause is no lack of progress
        if scan.state is not ScanState.PAUSED:
            scan.state = ScanState.PAUSED
            self.event("scan", f"scan {scan.id} paused")
        self._wait_period()
        self._publish(scan, None, still=scan.pause_reason or None)

    def _step(self, scan: Scan) -> None:
        stepper = scan.stepper
        if stepper is None:
            return
        recorder = scan.recorder
        if recorder is not None and recorder.error is not None:
            self._recording_failed(scan, recorder.error)
            return
        try:
            row = stepper.step()
        except BridgeLost:
            self._bridge_lost_mid_scan(scan)
            return
        except StopNow:
            self._finish(scan, ScanState.FAULT, ESTOP_REASON)
            return
        except SensorStale as exc:
            self._finish(scan, ScanState.FAULT, f"sensor stale: {exc}")
            return
        with self._lock:
            self._loop_times.append(time.monotonic())
            del self._loop_times[:-200]
        if row is not None:
            mode = str(row["mode"])
            tracking = mode == Mode.TRACKING.value
            scan.state = ScanState.TRACKING if tracking else ScanState.POSITIONING
            if mode == Mode.TRACKING.value and self._latest_bscan is not None:
                scan.tracked.append((int(self._latest_bscan.header.seq), dict(row)))
            recorder = scan.recorder
            if recorder is not None:
                reads = _reads(scan.sensing)
                try:
                    recorder.put_json(
                        "/telemetry", jsonable({**row, "reads": reads}), time.time_ns()
                    )
                except RecordingError as exc:
                    self._recording_failed(scan, recorder.error or exc)
                    return
        self._publish(scan, row)
        if row is not None:
            self._hold_if_markers_lost(scan, row)
            self._retract_if_pressing(scan)
        out = stepper.last
        if row is not None and out is not None and out.solution.source == "hold":
            # The verified QP gave no solution (osqp failed or its answer did not verify, and
            # the exact solver failed too): this step moved nothing. A few such steps in a row
            # hold; control.qp_hold_fault_steps of them end the scan.
            status = out.solution.osqp_status
            scan.qp_holds += 1
            if scan.qp_holds >= scan.scenario.config.control.qp_hold_fault_steps:
                reason = f"QP not solved (osqp: {status}): zero motion"
                if scan.qp_holds > 1:
                    reason += f" for {scan.qp_holds} steps"
                self._finish(scan, ScanState.FAULT, reason)
                return
            if scan.qp_holds == 1:
                self.event("qp", f"QP not solved (osqp: {status}) at k = {row['k']}: holding")
        elif row is not None:
            scan.qp_holds = 0
        if stepper.finished:
            result = stepper.result
            if result.done:
                self._finish(scan, ScanState.DONE, "path done")
            elif result.stalled:  # stalled at a point, or the step budget spent
                self._finish(scan, ScanState.STALLED, result.stopped_by)
            else:
                self._finish(scan, ScanState.FAULT, result.stopped_by or "the scan stopped")

    def wait_workers(self) -> None:
        """Wait until the report worker has started (a few s of CPU)."""
        self.outputs.worker.wait_warm()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        scan = self._active
        if scan is not None and scan.state not in FINAL_STATES:
            self._finish(scan, ScanState.ABORTED, "the controller stopped")
        self.outputs.close()
        self.reconfigure_planner.close()
        self.watch.close()
        self.client.close()
