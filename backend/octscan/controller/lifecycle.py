"""A scan from request to files: path, start, pause, resume, abort, its begin and its end.

Requests only set flags under the lock and return; the loop thread begins and ends scans. A
scan's end is said at once (its state and metrics); its files are written after, elsewhere
(:mod:`octscan.controller.scan_outputs`).
"""

from __future__ import annotations

import json
import time
import uuid
from typing import Any

from pydantic import ValidationError

from octscan.bridge import cdr, keys
from octscan.config import Config, apply_override, config_error
from octscan.controller.core import ControllerCore
from octscan.controller.live import LiveBridge, LiveModelPlant
from octscan.controller.recording import RecordingError, ScanRecorder
from octscan.controller.scan_outputs import (
    REPORT_NONE,
    REPORT_PENDING,
    REPORT_WRITTEN,
    ReportInputs,
    ScanOutput,
)
from octscan.controller.scans import FINAL_STATES, RequestRefused, Scan, ScanState, jsonable
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.metrics import scan_metrics
from octscan.scan.result import TIMELINE_COLUMNS
from octscan.scan.scan_path import ScanPath, scan_scenario
from octscan.scan.scenario import Scenario, build_scenario
from octscan.scan.sensing import ModelSensing, Sensing
from octscan.scan.stepper import ScanStepper
from octscan.types import FloatArray

FIRST_FRAME_TIMEOUT_S = 5.0
"""How long a scan's start waits for the bridge's first endoscope frame."""


def _reads(sensing: Sensing | None) -> dict[str, Any]:
    """What a step's sensing read (joint state stamp, frame and B-scan seq), for the recording."""
    owner = sensing if hasattr(sensing, "reads") else getattr(sensing, "plant", None)
    return dict(getattr(owner, "reads", {}) or {})


class LifecyclePart(ControllerCore):
    """The scans: requests, begin, end, release, the scans of earlier runs."""

    def set_path(self, path: ScanPath, options: list[str] | None = None) -> ScanPath:
        """Set the next scan's path and its controller options (config overrides).

        The path is built by the web process from the drawing; ConfigError if an option is
        not valid.
        """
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

    def current_path(self) -> ScanPath | None:
        with self._lock:
            return self._path

    def start(self) -> Scan:
        with self._lock:
            if self._active is not None and self._active.state not in FINAL_STATES:
                raise RequestRefused(f"scan {self._active.id} is running")
            if self.estop_engaged():
                raise RequestRefused("the E-stop is engaged: reset it first (/api/estop/reset)")
            if self.homing():
                raise RequestRefused("the robot is going home: start once it is there")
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
        scan.recorder.put_json("/path", jsonable({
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
        plant.stop_now = self.estop_engaged
        plant.on_gap.append(lambda s: self.event("gap", f"no B-scan for {s * 1e3:.0f} ms: holding"))
        if isinstance(plant, LiveModelPlant):
            sensing = ModelSensing(sc, plant)
        else:
            sensing = ImageSensing(sc, plant)
        scan.sensing = sensing
        # The stall watch on this process's clock (control.stall_timeout_s of real time). The
        # lift-and-reconfigure's search (up to seconds of SLSQP) runs in a worker process, the
        # loop holding the robot until its answer (scan/reconfigure_planner.py).
        scan.stepper = ScanStepper(sc, sensing, clock=time.monotonic,
                                   planner=self.reconfigure_planner)  # fmt: skip
        scan.begun_at_s = time.monotonic()
        if scan.recorder is not None:  # what the start's measurement read, for a replay
            scan.recorder.put_json("/reads_start", jsonable(_reads(sensing)), time.time_ns())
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

    def _finish(self, scan: Scan, state: ScanState, reason: str) -> None:
        """End a scan: its final state and metrics at once, its files right after (elsewhere).

        The loop only takes from the scan what its files need; the output writer
        (:mod:`octscan.controller.scan_outputs`) closes the recording, writes the files and has the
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
            if scan.begun_at_s is not None:  # the scan's own wall time, begin to end
                result.wall_time_s = time.monotonic() - scan.begun_at_s
            metrics = scan_metrics(result)
            metrics.update({"scan_id": scan.id, "state": state.value, "reason": scan.reason})
            metrics["transport"] = "service"
            scan.metrics = jsonable(metrics)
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
                recording=None if recorder is None else str(scan.directory / "scan.mcap"),
                bscan_spacing_mm=sc.config.path.bscan_spacing_mm,
                tissue_normal=sc.plane.m.tolist(),
            )
        summary = scan.summary() | {"state": state.value, "report": REPORT_PENDING}
        return ScanOutput(
            scan_id=scan.id,
            directory=scan.directory,
            summary=jsonable(summary),
            metrics=scan.metrics,
            timeline_columns=TIMELINE_COLUMNS,
            timeline=timeline,
            recorder=recorder,
            sensing=scan.sensing,
            report=report,
        )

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
