"""The web process's view of the system: the controller through its link, the bridge's images.

:class:`WebRuntime` is what the routes call. It asks the controller (through a
:class:`~octscan.service.controller_link.ControllerLink`) for everything that moves the robot
or changes a scan, reads the controller's published state for everything it shows, and takes
the endoscope frames and B-scans for the viewers from the bridge itself (an observer: no
heartbeat, no commands). An E-stop goes straight to the bridge, then to the controller. The
path is built here from the drawing and checked by a worker process; the controller receives
it built. The live along-path image and the 3D view are made here too, from the telemetry and
this process's own B-scans: nothing of it runs beside the control loop.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from octscan.bridge.client import BridgeClient
from octscan.config import Config
from octscan.controller.runtime import ControllerRuntime
from octscan.controller.scan_outputs import REPORT_PENDING, tracked_bscan
from octscan.controller.scans import FINAL_STATES, RequestRefused, ScanState, jsonable
from octscan.controller.telemetry import path_in_image
from octscan.perception.estimator import decode_bscan
from octscan.perception.joint_history import JointHistory
from octscan.scan.scan_path import ScanPath, build_path, preset_points
from octscan.scan.scenario import build_scenario
from octscan.service.access import ControlLease
from octscan.service.controller_link import ControllerLink
from octscan.types import FloatArray
from octscan.viz.scene3d import SceneState
from octscan.workers import Job, WorkerError, WorkerProcess

ALONG_PATH_SCALE = ("s_start_mm", "spacing_mm", "depth_pixel_mm")
"""The along-path image's scale, sent with it (the response's ``x-<key>`` headers)."""
MAX_RESAMPLED_POINTS = 5000
"""Points a path may have after resampling along the tissue (every ``path.spacing_mm``, 1 mm:
5 m of tissue); a longer one is refused before any check."""

PATH_CHECK_SLACK_S = 5.0
"""The path-check worker's answer may come this long after the check's own budget (its
pickling, a loaded machine) before the worker is given up on and killed."""

LEASE_PERIOD_S = 0.2
"""How often the web process tells the controller who holds the lease."""

NO_BRIDGE: dict[str, Any] = {
    "alive": False, "since_s": 0.0, "heartbeat_age_s": None, "state": None,
    "active_faults": [], "time_mode": None,
}  # fmt: skip


@dataclass(frozen=True)
class ScanInfo:
    """A scan as the controller reported it."""

    data: dict[str, Any]

    @property
    def id(self) -> str:
        return str(self.data["id"])

    @property
    def state(self) -> ScanState:
        return ScanState(self.data["state"])

    @property
    def metrics(self) -> dict[str, Any] | None:
        return self.data.get("metrics")

    @property
    def directory(self) -> Path:
        return Path(self.data["directory"])

    @property
    def files_ready(self) -> bool:
        return bool(self.data.get("files_ready", True))

    @property
    def report(self) -> str:
        return str(self.data.get("report", "none"))

    def summary(self) -> dict[str, Any]:
        keys = ("id", "state", "reason", "started_at_s", "ended_at_s", "path_points", "steps",
                "k", "report")  # fmt: skip
        return {k: self.data.get(k) for k in keys}


class LiveScan:
    """What this process keeps of the running scan: its tracking B-scans, the lens's trail."""

    def __init__(self, scan_id: str, path: ScanPath | None) -> None:
        self.scan_id = scan_id
        self.path = path
        self.tracked: list[tuple[Any, dict[str, Any]]] = []
        self.converted: list[Any] = []
        self.columns: dict[int, Any] = {}
        """The along-path image's column of each converted B-scan, by index (its cache)."""
        self.travelled: list[list[float]] = []
        self.last_bscan_seq = -1
        self.lock = threading.Lock()
        self.column_lock = threading.Lock()
        """Held while the along-path image is built (two consoles' requests share the cache)."""


class WebRuntime:
    """The controller, the bridge's images, the path check, as the routes see them."""

    def __init__(
        self,
        config: Config,
        link: ControllerLink,
        client: BridgeClient,
        lease: ControlLease,
        joints: JointHistory,
        feed_lease: bool = True,
    ) -> None:
        """``client``: the bridge as an observer (frames, B-scans, joint states, status).

        ``joints``: the joint-state history ``client`` fills. ``feed_lease``: tell the
        controller who holds the lease, a few times a second (a controller of its own process).
        """
        self.config = config
        self.base = build_scenario(config)
        self.link = link
        self.client = client
        self.lease = lease
        self.joints = joints
        self.telemetry = link.telemetry
        self.overlay = link.overlay
        self.controller: ControllerRuntime | None = None
        """The controller runtime when it runs in this process (tests); None across zenoh."""
        self.scene_listeners: list[Callable[[SceneState], None]] = []
        """Called with each step's 3D snapshot (the viser view's updater: it never blocks)."""
        self._path: ScanPath | None = None
        self._live: LiveScan | None = None
        self._stop = threading.Event()
        self._base_config_json = config.model_dump(mode="json")
        self.path_checker = WorkerProcess(
            "octscan-path-check",
            warm_modules=("octscan.scan.path_check",),
            # Its scenario built and a dry run's code paths run once before the first check.
            warm_job=Job("octscan.scan.path_check", "check_in_worker",
                         {"config": self._base_config_json, "path": None, "time_budget_s": 1.0}),
        )  # fmt: skip
        """Runs the path checks' dry runs (seconds of CPU) in a process of its own."""
        self._checks_lock = threading.Lock()
        self._checks_running: set[str] = set()
        """Whose checks run now (tokens' identities): one each."""
        self.path_checker.start()
        self._threads = [threading.Thread(target=self._follow, name="octscan-web-follow",
                                          daemon=True)]  # fmt: skip
        if feed_lease:
            self._threads.append(
                threading.Thread(target=self._feed_lease, name="octscan-web-lease", daemon=True)
            )
        for thread in self._threads:
            thread.start()

    # -- the controller's state ----------------------------------------------------------------
    def _state(self) -> dict[str, Any]:
        return self.link.state() or {}

    def controller_connected(self) -> bool:
        return self.link.connected() and self.link.state() is not None

    def bridge_state(self) -> dict[str, Any]:
        bridge = self._state().get("bridge")
        if bridge is None:
            return NO_BRIDGE | {"robot": self.config.bridge.robot_id}
        return dict(bridge)

    def active(self) -> ScanInfo | None:
        scan = self._state().get("scan")
        return None if scan is None else ScanInfo(scan)

    def loop_rate_hz(self) -> float:
        return float(self._state().get("loop_hz") or 0.0)

    def estop_engaged(self) -> bool:
        status = self.client.status.latest()
        bridge_says = status is not None and int(status.state) == 2
        return bool(self._state().get("estop_engaged")) or bridge_says

    def latched(self) -> dict[str, Any] | None:
        return self._state().get("fault_latched")

    def stream_stats(self) -> dict[str, dict[str, Any]]:
        return dict(self._state().get("streams") or {})

    @property
    def events(self) -> list[dict[str, Any]]:
        return self.link.events_since(0)

    def events_since(self, n: int) -> list[dict[str, Any]]:
        return self.link.events_since(n)

    # -- requests ------------------------------------------------------------------------------
    def event(self, kind: str, text: str) -> None:
        """An event of the web process (the lease) into the controller's log and recording."""
        try:
            self.link.call("event", {"kind": kind, "text": text})
        except RequestRefused:
            pass  # no controller to tell: the lease is the web process's own, it holds anyway

    def lease_lost(self, reason: str) -> None:
        self._send_lease()
        try:
            self.link.call("lease_lost", {"reason": reason})
        except RequestRefused:
            pass  # no controller: no scan to pause (one that runs pauses by the lease's silence)

    def estop(self, reason: str = "E-stop pressed by the operator") -> dict[str, Any] | None:
        """Straight to the bridge first (it latches its E-stop), then to the controller.

        Returns the controller's answer (it ends the running scan and answers once the scan's
        state is final: ``{"estop_engaged": true, "scan": {...} | null}``), None when it did
        not answer; the bridge holds either way.
        """
        self.client.stop(reason)
        try:
            return self.link.call("estop", {"reason": reason})
        except RequestRefused:
            return None

    async def estop_async(
        self, reason: str = "E-stop pressed by the operator"
    ) -> dict[str, Any] | None:
        """:meth:`estop` on the event loop, with no thread hand-off (``POST /api/estop``)."""
        self.client.stop(reason)
        try:
            return await self.link.call_async("estop", {"reason": reason})
        except RequestRefused:
            return None

    def estop_reset(self) -> None:
        self.link.call("estop_reset")

    def acknowledge(self, operator: str) -> dict[str, Any]:
        return self.link.call("ack", {"operator": operator})

    def q_measured(self) -> FloatArray:
        x = self.joints.latest()
        if x is None:
            raise RequestRefused("no joint state from the bridge yet", 503)
        return self.base.mapping.to_configuration(x)

    def path_now_px(self, path: ScanPath) -> list[list[float]] | None:
        """Where a path's points (F_c0, on the tissue) lie in the current image [px]."""
        x = self.joints.latest()
        if x is None:
            return None
        q = self.base.mapping.to_configuration(x)
        px = path_in_image(self.base.camera, path.axis_c0_mm, q)
        return [[float(u), float(v)] for u, v in px]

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
        path = build_path(self.base, points if points is not None else [], q, visibility_rect_px)
        # An absurd path is refused here, fast. (A 20,000-point zigzag over the image resamples
        # to ~16,000 points, 16 m of tissue; its check answered 3.7 MB of verdicts, seconds of
        # encoding.)
        n = len(path.axis_c0_mm)
        if n > MAX_RESAMPLED_POINTS:
            spacing = self.base.config.path.spacing_mm
            raise RequestRefused(
                f"the path is {n} points long after resampling along the tissue (one every "
                f"path.spacing_mm = {spacing:g} mm): at most {MAX_RESAMPLED_POINTS}",
                422,
            )
        return path

    def set_path(
        self,
        image_points_px: list[list[float]] | None = None,
        preset: str | None = None,
        visibility_rect_px: list[float] | None = None,
        options: list[str] | None = None,
    ) -> ScanPath:
        """Build the next scan's path here and set it, with its options, at the controller."""
        path = self.preview_path(image_points_px, preset, visibility_rect_px)
        self.link.call("set_path", {"path": path.to_json(), "options": list(options or [])})
        self._path = path
        return path

    def current_path(self) -> ScanPath | None:
        if not self._state().get("path_set", self._path is not None):
            return None
        if self._path is None:  # set before this process started: the controller has it
            data = self.link.call("path").get("path")
            self._path = None if data is None else ScanPath.from_json(data)
        return self._path

    def check(self, path: ScanPath, who: str = "") -> dict[str, Any]:
        """The path check (:func:`octscan.scan.path_check.check_path`) as JSON.

        It runs in the path-check worker process, within ``service.path_check_budget_s``: the
        points not decided by then come back "not checked". ``who`` (a token's identity) may
        have one check running at a time: a second one is refused (429), not queued.
        """
        with self._checks_lock:
            if who in self._checks_running:
                raise RequestRefused("a path check of yours is running: wait for its answer", 429)
            self._checks_running.add(who)
        try:
            return self._check(path)
        finally:
            with self._checks_lock:
                self._checks_running.discard(who)

    def _check(self, path: ScanPath) -> dict[str, Any]:
        from octscan.scan.path_check import not_checked

        budget_s = self.config.service.path_check_budget_s
        t0 = time.perf_counter()
        try:
            checked = self.path_checker.run(
                Job("octscan.scan.path_check", "check_in_worker",
                    {"config": self._base_config_json, "path": path, "time_budget_s": budget_s}),
                budget_s + PATH_CHECK_SLACK_S,
            )  # fmt: skip
        except WorkerError as exc:
            checked = not_checked(
                len(path.axis_c0_mm), f"not checked ({exc})", time.perf_counter() - t0
            ).to_json()
        result = jsonable(checked)
        result["points_px"] = path_in_image(
            self.base.camera, path.axis_c0_mm, self.q_measured()
        ).tolist()
        return dict(result)

    def _scan_request(self, op: str) -> ScanInfo:
        return ScanInfo(self.link.call(op)["scan"])

    def start(self) -> ScanInfo:
        self._send_lease()  # the controller knows the holder before the scan's first step
        return self._scan_request("start")

    def pause(self) -> ScanInfo:
        return self._scan_request("pause")

    def resume(self) -> ScanInfo:
        self._send_lease()
        return self._scan_request("resume")

    def abort(self) -> ScanInfo:
        return self._scan_request("abort")

    def home(self) -> dict[str, Any]:
        """Start the motion home at the controller (its loop runs it); its state."""
        self._send_lease()  # the controller knows the holder before the motion's first step
        return dict(self.link.call("home")["home"])

    def home_info(self) -> dict[str, Any] | None:
        """The last motion home's state (the controller's published state); None before one."""
        home = self._state().get("home")
        return None if home is None else dict(home)

    def scans(self) -> list[ScanInfo]:
        return [ScanInfo(s) for s in self.link.call("scans")["scans"]]

    def scan(self, scan_id: str) -> ScanInfo:
        active = self.active()
        if active is not None and active.id == scan_id:
            return active
        return ScanInfo(self.link.call("scan", {"id": scan_id})["scan"])

    def wait_files(self, scan_id: str, timeout_s: float) -> ScanInfo | None:
        """The scan once its recording is closed and its small files are written.

        None if that takes longer than ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            scan = ScanInfo(self.link.call("scan", {"id": scan_id})["scan"])
            if scan.files_ready:
                return scan
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)

    # -- what this process makes from the telemetry --------------------------------------------
    def _follow(self) -> None:
        """Each telemetry of a scan: the tracking B-scans (along-path image), the 3D view."""
        version = 0
        while not self._stop.is_set():
            version, telemetry = self.telemetry.wait_newer(version, 0.2)
            if telemetry is None or not telemetry.get("scan_id"):
                continue
            try:
                self._follow_step(telemetry)
            except Exception:  # noqa: S112  # a malformed step is skipped, the next one shown
                continue

    def _follow_step(self, telemetry: dict[str, Any]) -> None:
        scan_id = str(telemetry["scan_id"])
        live = self._live
        if live is None or live.scan_id != scan_id:
            live = self._live = LiveScan(scan_id, self._path)
        bscans = self.client.bscans
        bscan = None if bscans is None else bscans.latest()
        has_row = "t_x_mm" in telemetry and telemetry.get("mode") != ScanState.PAUSED.value
        if has_row:
            with live.lock:
                live.travelled.append([telemetry["t_x_mm"], telemetry["t_y_mm"],
                                       telemetry["t_z_mm"]])  # fmt: skip
                if (telemetry.get("mode") == ScanState.TRACKING.value and bscan is not None
                        and bscan.header.seq != live.last_bscan_seq):  # fmt: skip
                    live.last_bscan_seq = int(bscan.header.seq)
                    live.tracked.append((bscan, dict(telemetry)))
        if self.scene_listeners and telemetry.get("q_model") is not None:
            with live.lock:
                travelled = np.asarray(live.travelled) if len(live.travelled) > 1 else None
            state = SceneState.from_q(
                np.asarray(telemetry["q_model"], dtype=float),
                desired_path_c0_mm=None if live.path is None else live.path.axis_c0_mm,
                travelled_c0_mm=travelled,
                bscan_polar=None if bscan is None else decode_bscan(bscan),
                k=int(telemetry.get("k") or 0),
            )
            for listener in self.scene_listeners:
                listener(state)

    def along_path_png(
        self, scan_id: str, raw: bool = False
    ) -> tuple[bytes, dict[str, float]] | None:
        """The along-path OCT image of a scan so far (flattened), as PNG bytes, and its scale.

        Built here from the running scan's tracking B-scans; an ended scan's from its report:
        the report's figure, or with ``raw`` the flattened image itself (the console draws its
        own axes). The scale (``s_start_mm``, ``spacing_mm``: one column; ``depth_pixel_mm``:
        one row) is known for the running scan's image and the raw one, empty for the figure.
        None while there is none yet (no tracking step; the report being written).
        """
        from octscan.scan.report import along_path_image

        scan = self.scan(scan_id)
        live = self._live
        if scan.state in FINAL_STATES or live is None or live.scan_id != scan_id:
            report = scan.directory / "report"
            image_file = report / ("along_path_flattened.png" if raw else "along_path.png")
            if image_file.is_file():
                scale: dict[str, float] = {}
                sidecar = report / "along_path_columns.json"
                if raw and sidecar.is_file():
                    tags = json.loads(sidecar.read_text())
                    scale = {k: float(tags[k]) for k in ALONG_PATH_SCALE if k in tags}
                return image_file.read_bytes(), scale
            if scan.report == REPORT_PENDING or scan.state not in FINAL_STATES:
                return None
            raise RequestRefused(f"scan {scan_id} has no along-path image", 404)
        path = live.path
        if path is None:
            return None
        period_s = self.config.twin.control_period_s
        with live.lock:
            for message, row in live.tracked[len(live.converted) :]:
                live.converted.append(tracked_bscan(message, row, path.axis_c0_mm, period_s))
            cache = list(live.converted)
        if not cache:
            return None
        b = self.config.path.bscan_spacing_mm
        # Each B-scan's column is made once (column_cache), not on every request: rebuilt from
        # all of them, the image took a fifth of a core at the console's poll (every 1.5 s).
        with live.column_lock:
            image = along_path_image(cache, b, max_gap_mm=2.0 * b, column_cache=live.columns)
        ok, png = cv2.imencode(".png", image.flattened)
        if not ok:
            raise RequestRefused("the along-path image could not be encoded", 500)
        scale = {"s_start_mm": image.s_start_mm, "spacing_mm": image.spacing_mm,
                 "depth_pixel_mm": image.depth_pixel_mm}  # fmt: skip
        return bytes(png.tobytes()), scale

    # -- the lease, to the controller ----------------------------------------------------------
    def _send_lease(self) -> None:
        try:
            self.link.call("lease", {"holder": self.lease.holder(),
                                     "enable_lost": self.lease.enable_lost(),
                                     "sent_s": time.time()})  # fmt: skip
        except RequestRefused:
            pass  # the controller is not reachable: it pauses a scan by itself (silence)

    def _feed_lease(self) -> None:
        while not self._stop.wait(LEASE_PERIOD_S):
            self._send_lease()

    def wait_workers(self) -> None:
        """Wait until the path-check worker has started (a few s of CPU)."""
        self.path_checker.wait_warm()

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self.path_checker.close()
