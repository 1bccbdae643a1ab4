"""The service's running core: one bridge, one control loop thread, the scans it records.

:class:`ServiceRuntime` owns the bridge client (real time, images subscribed), the control loop
thread and the scans. Request handlers only call its methods, which validate, set a request
under a lock and return; every motion happens on the loop thread, at the sensor rate: each
step of a running scan is one :class:`~octscan.scan.stepper.ScanStepper` step on the live robot
(:mod:`octscan.service.live`), whose command waits for the next B-scan. While no scan runs, or a
scan is paused, the loop holds the robot where it is and keeps publishing the state.

The bridge may come and go: the loop watches its liveliness and heartbeat, says so in the
status, fails a running scan (the bridge's own watchdog holds the robot) and goes on.
"""

from __future__ import annotations

import json
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pydantic import ValidationError

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import session_settings
from octscan.config import Config, apply_override, config_error
from octscan.control.algorithm1 import Mode
from octscan.errors import OctscanError
from octscan.perception.estimator import decode_bscan
from octscan.perception.joint_history import JointHistory
from octscan.perception.oct_contact import ContactDetection
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.metrics import scan_metrics
from octscan.scan.result import TIMELINE_COLUMNS
from octscan.scan.scenario import Scenario, build_scenario
from octscan.scan.sensing import ModelSensing, Sensing
from octscan.scan.stepper import ScanStepper
from octscan.service.access import ControlLease
from octscan.service.bridge_watch import BridgeWatch
from octscan.service.live import BridgeLost, LiveBridge, LiveModelPlant, SensorStale
from octscan.service.recording import RecordingError, ScanRecorder
from octscan.service.scan_outputs import (
    REPORT_NONE,
    REPORT_PENDING,
    REPORT_WRITTEN,
    OutputWriter,
    ReportInputs,
    ScanOutput,
    tracked_bscan,
)
from octscan.service.scan_path import ScanPath, build_path, preset_points, scan_scenario
from octscan.service.stillness import why_still
from octscan.service.streams import Latest
from octscan.service.workers import Job, WorkerError, WorkerProcess
from octscan.types import FloatArray
from octscan.viz.scene3d import SceneState


class ScanState(StrEnum):
    """What a scan is doing; positioning and tracking are Algorithm 1's modes."""

    STARTING = "starting"
    POSITIONING = "positioning"
    TRACKING = "tracking"
    PAUSED = "paused"
    DONE = "done"
    ABORTED = "aborted"
    FAULT = "fault"


FINAL_STATES = frozenset({ScanState.DONE, ScanState.ABORTED, ScanState.FAULT})


PATH_CHECK_SLACK_S = 5.0
"""The path-check worker's answer may come this long after the check's own budget (its
pickling, a loaded machine) before the worker is given up on and killed."""

FIRST_FRAME_TIMEOUT_S = 5.0
"""How long a scan's start waits for the bridge's first endoscope frame."""


class RequestRefused(OctscanError):
    """A request that does not fit the service's state (409) or names nothing known (404)."""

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
    tracked: list[tuple[msg.BScan, dict[str, Any]]] = field(default_factory=list)
    dropped: int = 0
    """Messages the recorder could not take (its queue full)."""
    behind_reported_s: float = -1e9
    along_path_cache: list[Any] = field(default_factory=list)
    """TrackedBScan of ``tracked``, converted once (the console's live along-path image)."""
    travelled: list[list[float]] = field(default_factory=list)
    """The lens after each step, F_c0 [mm] (the 3D view's travelled path)."""
    first_frame: msg.EndoscopeFrame | None = None
    camera_stale_since_s: float | None = None
    """Monotonic time the camera went stale (images mode: the robot holds), None while fresh."""
    penetration_mm: float = 0.0
    """The newest B-scan's penetration estimate (its contact arc)."""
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


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating):
        return _jsonable(float(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


CONSTRAINT_NAMES = ("visibility_u", "visibility_v", "alpha", "beta", "d", "q_x", "q_y")
"""The rows of the QP's A (octscan.control.qp): eq. (20)'s two rows, then the bounds of Delta q."""


def active_constraints(y: FloatArray, tol: float = 1e-9) -> list[str]:
    """The QP rows whose multiplier is non-zero, by name, with the side (min or max)."""
    out = []
    for name, value in zip(CONSTRAINT_NAMES, np.asarray(y, dtype=float), strict=False):
        if abs(value) > tol:
            out.append(f"{name}_{'max' if value > 0 else 'min'}")
    return out


def path_in_image(camera: Any, axis_c0_mm: FloatArray, q: FloatArray) -> FloatArray:
    """(K, 2) pixels of path points (K, 3) in F_c0 seen by the camera at configuration q."""
    p = np.asarray(axis_c0_mm, dtype=float) - np.array([q[3], q[4], 0.0])
    uv = p @ np.asarray(camera.K).T
    return np.asarray(uv[:, :2] / uv[:, 2:3])


PROBE_ARROW_MM = 2.0
"""Length of the probe-direction arrow the endoscope view draws [mm]."""


def _direction_tip_px(
    camera: Any, lens_ck_mm: FloatArray, n: FloatArray, s_px: FloatArray
) -> FloatArray:
    """Where the probe's direction points in the image [px].

    The lens plus PROBE_ARROW_MM along n, projected, drawn from the estimated lens s_px (n is
    the same in F_c0 and F_ck).
    """
    K = np.asarray(camera.K)
    a, b = (K @ p for p in (lens_ck_mm, lens_ck_mm + PROBE_ARROW_MM * np.asarray(n)))
    return np.asarray(s_px) + (b[:2] / b[2] - a[:2] / a[2])


def _return_freed_memory() -> None:
    """Give the heap's freed pages back to the system (glibc's malloc_trim; elsewhere nothing).

    A scan frees tens of MB of arrays; glibc keeps freed memory in its arenas, and over hundreds
    of scans that shows as a slowly growing RSS although Python holds no more objects
    (tracemalloc: +0.1 MB per scan) - the soak benchmark's memory figure.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if name is None:
        return
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return
    trim.argtypes = [ctypes.c_size_t]
    trim(0)


def _last_contact(sensing: Sensing | None) -> ContactDetection | None:
    """The contact detection of the newest B-scan the scan's sensing processed."""
    for owner in (getattr(sensing, "plant", None), getattr(sensing, "estimator", None)):
        detection = getattr(owner, "last_contact", None)
        if isinstance(detection, ContactDetection):
            return detection
    return None


def _reads(sensing: Sensing | None) -> dict[str, Any]:
    """What a step's sensing read (joint state stamp, frame and B-scan seq), for the recording."""
    owner = sensing if hasattr(sensing, "reads") else getattr(sensing, "plant", None)
    return dict(getattr(owner, "reads", {}) or {})


class ServiceRuntime:
    """The bridge, the control loop and the scans of one ``octscan serve``."""

    def __init__(self, config: Config, recordings_dir: Path) -> None:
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
        self.lease = ControlLease(config.service.auth.enable_timeout_s)
        """Who may move the robot (octscan.service.access); a scan pauses without its holder."""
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
        self.scene_listeners: list[Callable[[SceneState], None]] = []
        """Called with each step's 3D snapshot (the viser view's updater: it never blocks)."""
        self.client = BridgeClient(
            session_settings(config, "backend"),
            robot=config.bridge.robot_id,
            heartbeat_period_s=config.bridge.heartbeat_period_s,
            subscribe_images=True,
            on_joint_state=lambda s: self.joints.add(s.header.stamp_ns, s.position),
            tap=self._tap,
        )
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
            config.service.report_timeout_s, self.event, on_freed=_return_freed_memory
        )
        """Writes ended scans' files; their reports in a worker process (never on the loop)."""
        self._base_config_json = config.model_dump(mode="json")
        self.path_checker = WorkerProcess(
            "octscan-path-check",
            warm_modules=("octscan.service.path_check",),
            # Its scenario built and a dry run's code paths run once before the first check.
            warm_job=Job("octscan.service.path_check", "check_in_worker",
                         {"config": self._base_config_json, "path": None, "time_budget_s": 1.0}),
        )  # fmt: skip
        """Runs the path checks' dry runs (seconds of CPU) in a process of its own."""
        self.path_checker.start()
        self._load_finished_scans()
        self._thread = threading.Thread(target=self._loop, name="octscan-control", daemon=True)
        self._thread.start()

    # -- the bridge -----------------------------------------------------------------------------
    def bridge_state(self) -> dict[str, Any]:
        presence = self.client.presence()
        hb = self.client.bridge_heartbeat.stats()
        status = self.client.status.latest()
        # The heartbeat watchdog (service/bridge_watch.py) decides, on its own thread.
        alive = presence.alive and self.watch.alive()
        return {
            "robot": self.config.bridge.robot_id,
            "alive": bool(alive),
            "since_s": presence.since_s,
            "heartbeat_age_s": hb.age_s,
            "state": None if status is None else int(status.state),
            "active_faults": [] if status is None else list(status.active_faults),
            "time_mode": None if status is None else status.time_mode,
            "heartbeat_silence_s": self.watch.silence_s(),
            "losses": self.watch.losses,
            "max_silence_s": self.watch.max_silence_s,
            "watchdog_priority": self.watch.priority,
        }

    def _on_bridge_watch(self, alive: bool, silence_s: float) -> None:
        """The watchdog thread saw the bridge come or go: say so at once (the recording too)."""
        if not alive:
            self._lost_since_start.set()
            self.event("bridge", f"bridge lost: no heartbeat for {silence_s * 1e3:.0f} ms")

    def bridge_lost(self) -> bool:
        """The bridge was declared lost since the running scan started (or is lost now)."""
        return self._lost_since_start.is_set() or not self.watch.alive()

    def bridge_latched(self) -> list[str]:
        """The bridge's latched faults (STATE_FAULT), from its latest status."""
        status = self.client.status.latest()
        if status is None or int(status.state) != msg.BridgeStatus.STATE_FAULT:
            return []
        return [str(code) for code in status.active_faults if code != "watchdog_hold"]

    def latched(self) -> dict[str, Any] | None:
        """What must be acknowledged before the next scan: the service's latch, the bridge's."""
        with self._lock:
            own = None if self._latched is None else dict(self._latched)
        bridge = self.bridge_latched()
        if own is None and not bridge:
            return None
        return {"service": own, "bridge": bridge}

    def acknowledge(self, operator: str) -> dict[str, Any]:
        """An operator acknowledges every latched fault: the service's and the bridge's."""
        with self._lock:
            scan = self._active
            if scan is not None and scan.state not in FINAL_STATES:
                raise RequestRefused(f"scan {scan.id} is still running: acknowledge once it ended")
            own, self._latched = self._latched, None
        bridge = self.bridge_latched()
        self.client.acknowledge_faults("", operator)
        cleared = ([own["code"]] if own is not None else []) + bridge
        what = ", ".join(cleared) or "nothing latched"
        self.event("fault", f"acknowledged by {operator}: {what}")
        return {"cleared": cleared}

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
        recorder = None if scan is None else scan.recorder
        if recorder is not None:
            try:
                recorder.put_json("/events", entry, time.time_ns())
            except RecordingError:
                pass  # the scan's recording has just been closed

    # -- requests (called by the API; quick, never move the robot) ------------------------------
    def q_measured(self) -> FloatArray:
        x = self.joints.latest()
        if x is None:
            raise RequestRefused("no joint state from the bridge yet", 503)
        return self.base.mapping.to_configuration(x)

    def set_path(
        self,
        image_points_px: list[list[float]] | None = None,
        preset: str | None = None,
        visibility_rect_px: list[float] | None = None,
        options: list[str] | None = None,
    ) -> ScanPath:
        """Set the next scan's path, and its controller options as config overrides."""
        path = self.preview_path(image_points_px, preset, visibility_rect_px)
        base = self._options_scenario(options or [])
        with self._lock:
            if self._active is not None and self._active.state not in FINAL_STATES:
                raise RequestRefused("a scan is running: abort it before setting a new path")
            self._path = path
            self._path_base = base
            self._active = None  # the last scan has ended: the console is idle again
        self.event("path", f"path of {len(path.axis_c0_mm)} points set")
        return path

    def _options_scenario(self, options: list[str]) -> Scenario:
        """The service's scenario with a scan's controller options (ConfigError if invalid)."""
        if not options:
            return self.base
        data = self.config.model_dump(mode="json")
        for assignment in options:
            apply_override(data, assignment)
        try:
            return build_scenario(Config.model_validate(data))
        except ValidationError as exc:
            raise config_error(exc) from exc

    def preview_path(
        self,
        image_points_px: list[list[float]] | None = None,
        preset: str | None = None,
        visibility_rect_px: list[float] | None = None,
    ) -> ScanPath:
        """A path from the current configuration, without setting it."""
        if (image_points_px is None) == (preset is None):
            raise RequestRefused("give either image_points or preset", 422)
        q = self.q_measured()
        points = preset_points(self.base, preset, q) if preset is not None else image_points_px
        return build_path(self.base, points if points is not None else [], q, visibility_rect_px)

    def check(self, path: ScanPath) -> dict[str, Any]:
        """The path check (:func:`octscan.service.path_check.check_path`) as JSON.

        It runs in the path-check worker process, within ``service.path_check_budget_s``: the
        points not decided by then come back "not checked" (never the loop's GIL, never more
        than the budget and the worker's round trip).
        """
        from octscan.service.path_check import not_checked

        budget_s = self.config.service.path_check_budget_s
        t0 = time.perf_counter()
        try:
            checked = self.path_checker.run(
                Job("octscan.service.path_check", "check_in_worker",
                    {"config": self._base_config_json, "path": path, "time_budget_s": budget_s}),
                budget_s + PATH_CHECK_SLACK_S,
            )  # fmt: skip
        except WorkerError as exc:
            checked = not_checked(
                len(path.axis_c0_mm), f"not checked ({exc})", time.perf_counter() - t0
            ).to_json()
        result = _jsonable(checked)
        result["points_px"] = path_in_image(
            self.base.camera, path.axis_c0_mm, self.q_measured()
        ).tolist()
        return dict(result)

    def current_path(self) -> ScanPath | None:
        with self._lock:
            return self._path

    def start(self) -> Scan:
        with self._lock:
            if self._active is not None and self._active.state not in FINAL_STATES:
                raise RequestRefused(f"scan {self._active.id} is running")
            if self.estop_engaged():
                raise RequestRefused("the E-stop is engaged: reset it first (/api/estop/reset)")
            if self._latched is not None:
                raise RequestRefused(
                    f"a fault is latched ({self._latched['code']}: {self._latched['reason']}): "
                    "an operator must acknowledge it first (POST /api/fault/ack)"
                )
            if bridge_faults := self.bridge_latched():
                raise RequestRefused(
                    f"the bridge has a latched fault ({', '.join(bridge_faults)}): an operator "
                    "must acknowledge it first (POST /api/fault/ack)"
                )
            if self._path is None:
                raise RequestRefused("no path: POST /api/path first")
            if not self.bridge_state()["alive"]:
                raise RequestRefused("the robot bridge is not connected", 503)
            scan_id = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
            directory = self.recordings_dir / scan_id
            directory.mkdir(parents=True)
            scan = Scan(scan_id, directory, self._path, scan_scenario(self._path_base, self._path))
            self._lost_since_start.clear()
            self._scans[scan_id] = scan
            self._active = scan
        self.event("scan", f"scan {scan_id} requested")
        return scan

    def pause(self) -> Scan:
        with self._lock:
            scan = self._running()
            scan.pause_requested = True
        return scan

    def resume(self) -> Scan:
        with self._lock:
            scan = self._running()
            if scan.state is not ScanState.PAUSED and not scan.pause_requested:
                raise RequestRefused(f"scan {scan.id} is not paused")
            scan.pause_requested = False
            scan.pause_reason = ""
        return scan

    def abort(self) -> Scan:
        with self._lock:
            scan = self._running()
            scan.abort_requested = True
        return scan

    def lease_lost(self, reason: str) -> None:
        """The control lease changed hands or its enable stopped: a running scan pauses."""
        with self._lock:
            scan = self._active
            running = scan is not None and scan.state not in FINAL_STATES
            if running and scan is not None and not scan.pause_requested:
                scan.pause_requested = True
                scan.pause_reason = f"paused: {reason}"
            else:
                running = False
        if running:
            self.event("lease", f"scan paused: {reason}")

    def estop(self, reason: str = "E-stop pressed by the operator") -> None:
        """Stop the robot now: the bridge latches its E-stop; a running scan ends in fault.

        The E-stop goes to the bridge from the caller's thread, before anything else; the
        control thread then ends the scan (it sends nothing while the E-stop is engaged).
        """
        self.client.estop(True, reason)
        with self._lock:
            self._estop_engaged = True
        self.event("estop", f"E-stop engaged: {reason}")

    def estop_reset(self) -> None:
        """Release the bridge's E-stop; nothing moves until a new scan starts."""
        with self._lock:
            scan = self._active
            if scan is not None and scan.state not in FINAL_STATES:
                raise RequestRefused(f"scan {scan.id} is still ending; reset when it has")
            self._estop_engaged = False
        self.client.estop(False, "reset by the operator")
        self.event("estop", "E-stop reset")

    def estop_engaged(self) -> bool:
        """Engaged here, or the bridge says its E-stop is (engaged by anyone)."""
        status = self.client.status.latest()
        return self._estop_engaged or (status is not None and int(status.state) == 2)

    def stream_stats(self) -> dict[str, dict[str, Any]]:
        """Each bridge stream's counts, rate [Hz] and age [s] (None before the first)."""
        return {
            name: _jsonable(asdict(stats) | {"seq_gaps": self.seq_gaps.get(name, 0)})
            for name, stats in self.client.stream_stats().items()
        }

    def events_since(self, n: int) -> list[dict[str, Any]]:
        with self._lock:
            return [e for e in self.events if e["n"] > n]

    def along_path_png(self, scan_id: str) -> bytes | None:
        """The along-path OCT image of a scan so far (flattened), as PNG bytes.

        Built from the scan's tracking B-scans up to now; None while it has none yet.
        """
        from octscan.service.report import along_path_image

        scan = self.scan(scan_id)
        if scan.path is None or scan.released:
            image_file = scan.directory / "report" / "along_path.png"
            if image_file.is_file():
                return image_file.read_bytes()
            if scan.report == REPORT_PENDING:
                return None  # the report that draws it is being written: not yet, as before it

            raise RequestRefused(f"scan {scan_id} has no along-path image", 404)
        cache = self._converted(scan)
        if not cache:
            return None
        image = along_path_image(cache, max_gap_mm=1.5 * scan.scenario.config.path.spacing_mm)
        ok, png = cv2.imencode(".png", image.flattened)
        if not ok:
            raise RequestRefused("the along-path image could not be encoded", 500)
        return bytes(png.tobytes())

    def _running(self) -> Scan:
        scan = self._active
        if scan is None or scan.state in FINAL_STATES:
            raise RequestRefused("no scan is running")
        return scan

    def scan(self, scan_id: str) -> Scan:
        with self._lock:
            scan = self._scans.get(scan_id)
        if scan is None:
            raise RequestRefused(f"no scan {scan_id!r}", 404)
        return scan

    def scans(self) -> list[Scan]:
        with self._lock:
            return sorted(self._scans.values(), key=lambda s: s.started_at_s)

    def active(self) -> Scan | None:
        with self._lock:
            return self._active

    def loop_rate_hz(self) -> float:
        now = time.monotonic()
        with self._lock:
            return sum(1 for t in self._loop_times if t >= now - 1.0) / 1.0

    # -- the loop thread ------------------------------------------------------------------------
    def _loop(self) -> None:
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
            self._finish(scan, ScanState.FAULT, "E-stop engaged")
            return
        if scan.abort_requested:
            self._finish(scan, ScanState.ABORTED, "aborted by the operator")
            return
        if scan.stepper is None:
            self._begin(scan)
            return
        if not scan.pause_requested and scan.stepper is not None:
            if self.lease.holder() is None:
                self.lease_lost("no one holds the control lease")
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
        x = self.joints.latest()
        q = None if x is None else self.base.mapping.to_configuration(x)
        last = self._active
        estop = self.estop_engaged()
        latched = self.latched()
        if estop:
            still = "E-stop engaged: reset it to scan again"
        elif latched is not None:
            codes = ([latched["service"]["code"]] if latched["service"] else []) + latched["bridge"]
            still = f"fault latched ({', '.join(codes)}): an operator must acknowledge it"
        elif not alive:
            still = "the robot bridge is not connected"
        elif last is not None and last.state is ScanState.FAULT:
            still = f"fault: {last.reason}"
        else:
            still = "no scan running"
        self.telemetry.publish(_jsonable({
            "time_s": time.time(), "scan_id": None, "mode": "idle", "bridge_alive": alive,
            "q": None if q is None else q.tolist(), "loop_hz": self.loop_rate_hz(),
            "scan_state": None if last is None else last.state.value,
            "scan_reason": None if last is None else last.reason,
            "last_scan_id": None if last is None else last.id,
            "estop_engaged": estop, "why_still": still, "fault_latched": latched,
        }))  # fmt: skip
        path = self._path
        if path is not None and q is not None:
            px = path_in_image(self.base.camera, path.axis_c0_mm, q).tolist()
            self.overlay.publish({"path_px": px, "k": None, "probe_px": None, "covered": None})

    def _hold_tick(self, scan: Scan) -> None:
        """Paused: keep commanding where the scan stopped (no watchdog hold, no drift)."""
        stepper = scan.stepper
        if stepper is not None:
            self.client.send_joint_command(scan.scenario.mapping.to_joints(stepper.q_cmd))
        if scan.state is not ScanState.PAUSED:
            scan.state = ScanState.PAUSED
            self.event("scan", f"scan {scan.id} paused")
        self._wait_period()
        self._publish(scan, None, still=scan.pause_reason or None)

    def _camera_stale(self, scan: Scan) -> bool:
        """Images mode: no endoscope frame for ``service.camera_stale_frames`` periods: hold.

        The probe's pose comes from the images; without them the controller would move on the
        model alone. The robot holds where it was sent (the last target re-sent each period),
        a ``gap`` event says so, and the scan goes on by itself when frames come again.
        """
        frames_n = self.config.service.camera_stale_frames
        frames = self.client.frames
        if frames_n <= 0 or frames is None or scan.scenario.config.perception.mode != "images":
            return False
        age = frames.stats().age_s
        limit_s = (frames_n + 0.5) / self.config.twin.camera_rate_hz
        now = time.monotonic()
        if age is not None and age <= limit_s:
            if scan.camera_stale_since_s is not None:
                held_ms = (now - scan.camera_stale_since_s) * 1e3
                scan.camera_stale_since_s = None
                self.event("gap", f"endoscope frames again after holding {held_ms:.0f} ms")
            return False
        if scan.camera_stale_since_s is None:
            scan.camera_stale_since_s = now
            silent = "never" if age is None else f"{age * 1e3:.0f} ms"
            self.event("gap", f"no endoscope frame for {silent} ({frames_n} frames): holding")
        stepper = scan.stepper
        if stepper is not None:
            self.client.send_joint_command(scan.scenario.mapping.to_joints(stepper.q_cmd))
        self._wait_period()
        self._publish(scan, None, still="holding: the endoscope camera is stale")
        return True

    def _retract_if_pressing(self, scan: Scan) -> None:
        """Retract when the contact arc says the sheath presses in too deep.

        Beyond ``service.penetration_limit_mm`` the lens moves ``service.retract_mm`` along the
        tissue normal and the scan holds (paused) until the operator resumes.
        """
        from octscan.perception.oct_penetration import penetration_mm

        stepper = scan.stepper
        detection = _last_contact(scan.sensing)
        if stepper is None or detection is None:
            return
        sc = scan.scenario
        scan.penetration_mm = penetration_mm(detection, sc.config.robot.sheath_radius_mm)
        limit = self.config.service.penetration_limit_mm
        if scan.penetration_mm <= limit or scan.pause_requested:
            return
        m = np.asarray(stepper.sensing.normal(), dtype=float)
        probe = sc.model.probe(stepper.q_cmd)
        # The instrument's joints only (the camera stays): the least-squares motion of the lens
        # by retract_mm along m, within the joint limits.
        dq_ins = np.linalg.lstsq(probe.J_ins, m * self.config.service.retract_mm, rcond=None)[0]
        limits = sc.controller.limits
        q_new = stepper.q_cmd.copy()
        q_new[:3] += dq_ins
        stepper.q_cmd = np.clip(q_new, limits.q_min, limits.q_max)
        self.client.send_joint_command(sc.mapping.to_joints(stepper.q_cmd))
        scan.pause_requested = True
        scan.pause_reason = f"retracted: pressing in {scan.penetration_mm:.2f} mm (limit {limit:g})"
        self.event("penetration", f"penetration {scan.penetration_mm:.2f} mm over the limit "
                                  f"{limit:g} mm: retracted {self.config.service.retract_mm:g} mm "
                                  "along the tissue normal; resume when ready")  # fmt: skip

    def _begin(self, scan: Scan) -> None:
        sc = scan.scenario
        scan.recorder = ScanRecorder(
            scan.directory / "scan.mcap",
            metadata={"scan_id": scan.id, "perception_mode": sc.config.perception.mode},
        )
        # What the client already holds when the scan begins (its first reading may be one of
        # these): the recording starts with them, so that a replay has what the scan read.
        for suffix, cache in ((keys.STATE_JOINTS, self.client.joints),
                              (keys.CAMERA_FRAME, self.client.frames),
                              (keys.OCT_BSCAN, self.client.bscans),
                              (keys.SIM_TRUTH, self.client.truth)):  # fmt: skip
            held = None if cache is None else cache.latest()
            if held is not None:
                scan.recorder.put_bridge(f"/{suffix}", held.MSG, cdr.encode(held),
                                         log_time_ns=time.time_ns(),
                                         publish_time_ns=held.header.stamp_ns,
                                         sequence=held.header.seq)  # fmt: skip
        path = scan.live_path
        scan.recorder.put_json("/path", _jsonable({
            "image_points_px": path.image_points_px.tolist(), "drawn_px": path.drawn_px.tolist(),
            "axis_c0_mm": path.axis_c0_mm.tolist(), "q_drawing": path.q_drawing.tolist(),
            "visibility_rect_px": list(path.visibility_rect_px),
            "config": sc.config.model_dump(mode="json"),
        }), time.time_ns())  # fmt: skip
        stale = sc.config.service.sensor_timeout_s
        frames = self.client.frames
        if frames is not None and frames.latest() is None:
            # The path is drawn on a frame: wait for the camera (a bridge that just started).
            frames.wait_for_next(FIRST_FRAME_TIMEOUT_S)
        scan.first_frame = None if frames is None else frames.latest()
        if scan.first_frame is None and sc.config.perception.mode == "images":
            self._finish(scan, ScanState.FAULT, "no endoscope frame from the bridge")
            return
        sensing: Sensing
        plant = (LiveBridge if sc.config.perception.mode == "images" else LiveModelPlant)(
            self.client, self.joints, sc, stale
        )
        plant.on_command.append(lambda seq, x, q: self._record_command(scan, seq, x, q))
        plant.bridge_lost = self.bridge_lost
        plant.on_gap.append(lambda s: self.event("gap", f"no B-scan for {s * 1e3:.0f} ms: holding"))
        if isinstance(plant, LiveModelPlant):
            sensing = ModelSensing(sc, plant)
        else:
            sensing = ImageSensing(sc, plant)
        scan.sensing = sensing
        scan.stepper = ScanStepper(sc, sensing)
        if scan.recorder is not None:  # what the start's measurement read, for a replay
            scan.recorder.put_json("/reads_start", _jsonable(_reads(sensing)), time.time_ns())
        scan.state = ScanState.POSITIONING
        self.event("scan", f"scan {scan.id} started ({len(scan.live_path.axis_c0_mm)} points)")

    def _record_command(self, scan: Scan, seq: int, x: FloatArray, q: FloatArray) -> None:
        recorder = scan.recorder
        if recorder is not None:
            data = {"seq": seq, "x": [float(v) for v in x], "q": [float(v) for v in q]}
            try:
                if not recorder.put_json("/cmd/joints", data, time.time_ns()):
                    self._recording_behind(scan)
            except RecordingError:
                # The recorder failed between the step's check and this command: the step's
                # own record raises it again and ends the scan with its alarm
                # (_recording_failed), not as a control loop error.
                pass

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
                scan.tracked.append((self._latest_bscan, dict(row)))
            recorder = scan.recorder
            if recorder is not None:
                reads = _reads(scan.sensing)
                try:
                    recorder.put_json(
                        "/telemetry", _jsonable({**row, "reads": reads}), time.time_ns()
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
            # the exact solver failed too): this step moved nothing; the scan stops here.
            status = out.solution.osqp_status
            self._finish(scan, ScanState.FAULT, f"QP not solved (osqp: {status}): zero motion")
            return
        if stepper.finished:
            result = stepper.result
            if result.done:
                self._finish(scan, ScanState.DONE, "path done")
            elif result.stopped_by:
                self._finish(scan, ScanState.FAULT, result.stopped_by)
            else:
                self._finish(scan, ScanState.DONE, "step budget (control.max_steps) spent")

    def _hold_if_markers_lost(self, scan: Scan, row: dict[str, Any]) -> None:
        """Images mode: a marker lost beyond ``service.markers_lost_hold_frames`` pauses the scan.

        The probe pose then rests on the model alone (VI-A); the operator looks and resumes.
        """
        limit = self.config.service.markers_lost_hold_frames
        lost = max(float(row.get("marker0_frames_lost", math.nan)),
                   float(row.get("marker1_frames_lost", math.nan)))  # fmt: skip
        if limit <= 0 or not math.isfinite(lost) or lost <= limit or scan.pause_requested:
            return
        scan.pause_requested = True
        scan.pause_reason = f"held: a marker lost for {lost:.0f} frames"
        self.event("markers", f"scan held: a marker lost for {lost:.0f} frames (over {limit}); "
                              "resume when the markers are in view again")  # fmt: skip

    def _recording_failed(self, scan: Scan, error: BaseException) -> None:
        """The recording cannot be written (a full disk, a failing drive): the scan stops.

        No scan goes on unrecorded. The robot holds: the service sends no command after a
        fault, and the bridge's watchdog holds it within its timeout; the alarm is an event.
        """
        reason = f"recording failed, scan stopped: {error}"
        self.event("alarm", reason)
        self._finish(scan, ScanState.FAULT, reason)

    def _publish(self, scan: Scan, row: dict[str, Any] | None, still: str | None = None) -> None:
        stepper = scan.stepper
        if stepper is None:
            return
        if row is not None:
            scan.travelled.append([row["t_x_mm"], row["t_y_mm"], row["t_z_mm"]])
        model = stepper.sensing.model(stepper.q_cmd)  # once per step: the 3D view and the arrow
        if self.scene_listeners:
            bscan = self._latest_bscan
            state = SceneState.from_q(
                model.q,
                desired_path_c0_mm=scan.live_path.axis_c0_mm,
                travelled_c0_mm=np.asarray(scan.travelled) if len(scan.travelled) > 1 else None,
                bscan_polar=None if bscan is None else decode_bscan(bscan),
                k=int(stepper.progress.k),
            )
            for listener in self.scene_listeners:
                listener(state)
        out = stepper.last
        sensing = scan.sensing
        k = int(stepper.progress.k)
        points = len(scan.live_path.axis_c0_mm)
        thresholds = scan.scenario.thresholds
        telemetry: dict[str, Any] = {
            "time_s": time.time(), "scan_id": scan.id, "mode": scan.state.value,
            "bridge_alive": self._bridge_alive, "k": k, "path_points": points,
            "loop_hz": self.loop_rate_hz(), "q": stepper.q_cmd.tolist(),
            "thresholds": {"orientation": thresholds.orientation,
                           "image_px": thresholds.image_px},
            "why_still": (still or "paused by the operator") if row is None else None,
            "penetration_mm": scan.penetration_mm,
            "fault_latched": self.latched(),
        }  # fmt: skip
        if row is not None:
            telemetry.update({name: row[name] for name in TIMELINE_COLUMNS})
            telemetry["mode"] = scan.state.value
        if out is not None:
            active = active_constraints(out.solution.y)
            telemetry.update({
                "qp_status": out.solution.source, "solve_ms": out.solution.solve_time_s * 1e3,
                "active_constraints": active,
            })  # fmt: skip
            if row is not None:
                limits = scan.scenario.controller.limits
                telemetry["why_still"] = why_still(
                    [row[c] for c in ("dalpha_rad", "dbeta_rad", "dd_mm", "dqx_mm", "dqy_mm")],
                    active, stepper.q_cmd, limits.q_min, limits.q_max,
                    qp_source=out.solution.source, tracking=row["mode"] == Mode.TRACKING.value,
                    contact_state=int(row["contact_state"]),
                    thresholds_held=bool(row["thresholds_held"]),
                )  # fmt: skip
        self.telemetry.publish(_jsonable(telemetry))
        if sensing is not None:
            # The whole path in the current image, as the controller sees it, in one pass: the
            # board's (images) or the model camera's (model) projection.
            if isinstance(sensing, ModelSensing):
                q_now = sensing.plant.true_q()  # the joint state this step read
                path_px = path_in_image(scan.scenario.camera, scan.live_path.axis_c0_mm, q_now)
            elif isinstance(sensing, ImageSensing):
                path_px = sensing.desired_path_px()
            else:
                return
            path_px = path_px.tolist()
            sensed = stepper.sensed
            reached = stepper.progress.reached
            self.overlay.publish(_jsonable({
                "path_px": path_px, "k": k, "probe_px": sensed.s_px.tolist(),
                "probe_n": sensed.n.tolist(), "covered": [bool(r) for r in reached],
                "probe_tip_px": _direction_tip_px(
                    scan.scenario.camera, model.t_ck_oct,
                    sensed.n, sensed.s_px,
                ).tolist(),
            }))  # fmt: skip

    def _bridge_lost_mid_scan(self, scan: Scan) -> None:
        """The bridge's heartbeat stopped during a scan: fault, latched until acknowledged.

        A bridge that comes back (restarted, link restored) finds the scan ended and the
        service refusing to start until an operator has looked.
        """
        # The silence the watchdog declared the loss on (a brief one may be over by now).
        silence = self.watch.lost_silence_s if self._lost_since_start.is_set() else None
        silence = self.watch.silence_s() if silence is None else silence
        reason = "the robot bridge was lost" + (
            f" (no heartbeat for {silence * 1e3:.0f} ms)" if silence is not None else ""
        )
        with self._lock:
            self._latched = {"code": "bridge_lost", "reason": reason, "scan_id": scan.id,
                             "time_s": self.watch.lost_at_s or time.time()}  # fmt: skip
        self._finish(scan, ScanState.FAULT, reason)

    def _fail_active(self, reason: str) -> None:
        scan = self._active
        if scan is not None and scan.state not in FINAL_STATES:
            self._finish(scan, ScanState.FAULT, reason)

    def _finish(self, scan: Scan, state: ScanState, reason: str) -> None:
        """End a scan: its final state and metrics at once, its files right after (elsewhere).

        The loop only takes from the scan what its files need; the output writer
        (:mod:`octscan.service.scan_outputs`) closes the recording, writes the files and has the
        report rendered in a worker process. A client that sees the final state reads the
        metrics at once; the recording once it is closed (the download waits for it); the
        report once the summary's ``report`` says ``written``.
        """
        scan.reason = reason
        scan.ended_at_s = time.time()
        if state is not ScanState.FAULT or self.watch.alive():
            # Done commanding on purpose: the bridge holds without latching (protocol minor 1).
            # After a fault too, unless the bridge is gone: its latch is then what it should do.
            self.client.hold(f"scan {scan.id} {state.value}")
        output: ScanOutput | None = None
        recorder, scan.recorder = scan.recorder, None
        try:
            if recorder is not None:
                recorder.put_json("/events", {"kind": "end", "state": state.value,
                                              "reason": reason}, time.time_ns())  # fmt: skip
        except RecordingError:
            pass  # a recording that failed (its fault is what ended the scan) is closed as it is
        try:
            output = self._output_of(scan, state, recorder)
        except Exception as exc:  # the scan's end must be said whatever its files do
            self.event("error", f"scan {scan.id}: preparing its outputs failed: {exc!r}")
        finally:
            if output is not None:
                scan.report = REPORT_PENDING
                scan.files_ready = output.files_ready
            self._release(scan)
            scan.state = state
            self.event("scan", f"scan {scan.id} {state.value}: {reason}")
        if output is not None:
            self.outputs.submit(output, lambda report: setattr(scan, "report", report))

    def _release(self, scan: Scan) -> None:
        """Let an ended scan's working data go (tens of MB each): its files hold the record.

        Without this a service that runs scans all day grows by its B-scans, decoded copies,
        timeline and estimator, scan after scan (the soak benchmark's memory figure). The freed
        heap goes back to the system on the output writer's thread, once the files are written.
        """
        stepper = scan.stepper
        if stepper is not None:
            scan.final_steps = int(stepper.steps)
            scan.final_k = int(stepper.progress.k)
        with self._along_lock:
            scan.tracked = []
            scan.along_path_cache = []
        scan.travelled = []
        scan.first_frame = None
        scan.stepper = None
        scan.sensing = None
        scan.released = True

    def _output_of(self, scan: Scan, state: ScanState, recorder: Any) -> ScanOutput:
        """What the scan's files are written from (its metrics computed now: a few ms)."""
        stepper = scan.stepper
        stepped = stepper is not None and stepper.steps > 0
        timeline = None
        if stepper is not None and stepped:
            result = stepper.result
            metrics = scan_metrics(result)
            metrics.update({"scan_id": scan.id, "state": state.value, "reason": scan.reason})
            metrics["transport"] = "service"
            scan.metrics = _jsonable(metrics)
            timeline = result.timeline
        report = None
        if stepper is not None and stepped and scan.first_frame is not None:
            path = scan.live_path
            sc = scan.scenario
            with self._along_lock:
                tracked = list(scan.tracked)
            report = ReportInputs(
                title=f"octscan scan {scan.id}",
                first_frame=scan.first_frame,
                drawn_px=path.drawn_px,
                axis_c0_mm=path.axis_c0_mm,
                visibility_rect_px=path.visibility_rect_px,
                timeline=stepper.result.timeline,
                tracked=tracked,
                thresholds=(sc.thresholds.orientation, sc.thresholds.image_px),
                spacing_mm=sc.config.path.spacing_mm,
                control_period_s=sc.config.twin.control_period_s,
                metadata={"scan_id": scan.id, "state": state.value, "reason": scan.reason},
            )
        summary = scan.summary() | {"state": state.value, "report": REPORT_PENDING}
        return ScanOutput(
            scan_id=scan.id,
            directory=scan.directory,
            summary=_jsonable(summary),
            metrics=scan.metrics,
            timeline_columns=TIMELINE_COLUMNS,
            timeline=timeline,
            recorder=recorder,
            sensing=scan.sensing,
            report=report,
        )

    def _converted(self, scan: Scan) -> list[Any]:
        """The scan's tracking B-scans so far as TrackedBScan (each converted once)."""
        with self._along_lock:
            tracked = list(scan.tracked)
            cache = scan.along_path_cache
            for message, row in tracked[len(cache) :]:
                cache.append(tracked_bscan(message, row, scan.live_path.axis_c0_mm,
                                           scan.scenario.config.twin.control_period_s))
            return list(cache)

    def _load_finished_scans(self) -> None:
        """Scans of earlier runs of the service, from their folders (their files are the record)."""
        for summary_file in sorted(self.recordings_dir.glob("*/scan.json")):
            try:
                data = json.loads(summary_file.read_text())
            except (OSError, ValueError):
                continue
            metrics_file = summary_file.with_name("metrics.json")
            scan = Scan(
                id=str(data.get("id", summary_file.parent.name)),
                directory=summary_file.parent,
                path=None,
                scenario=self.base,
                state=ScanState(data.get("state", "done")),
                reason=str(data.get("reason", "")),
                started_at_s=float(data.get("started_at_s", 0.0)),
                ended_at_s=data.get("ended_at_s"),
                metrics=json.loads(metrics_file.read_text()) if metrics_file.is_file() else None,
                # Its report was written, or never will be (the service stopped before).
                report=REPORT_WRITTEN if (summary_file.parent / "report" / "report.json").is_file()
                else REPORT_NONE,
            )  # fmt: skip
            self._scans[scan.id] = scan

    def wait_workers(self) -> None:
        """Wait until the report and path-check workers have started (a few s of CPU each)."""
        self.outputs.worker.wait_warm()
        self.path_checker.wait_warm()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        scan = self._active
        if scan is not None and scan.state not in FINAL_STATES:
            self._finish(scan, ScanState.ABORTED, "the service stopped")
        self.outputs.close()
        self.path_checker.close()
        self.watch.close()
        self.client.close()
