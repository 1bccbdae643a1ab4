"""The controller's supervisor: the bridge's heartbeat, latches, E-stop, lease and holds.

The holds are those the loop makes on its own: a stale camera, lost markers, pressing in.

The heartbeat watchdog itself runs on its own thread at real-time priority where allowed
(:mod:`octscan.controller.bridge_watch`); these methods read what it decided.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from octscan.bridge import messages as msg
from octscan.controller.core import ControllerCore
from octscan.controller.scans import FINAL_STATES, RequestRefused, Scan, ScanState
from octscan.perception.oct_contact import ContactDetection
from octscan.scan.sensing import Sensing


def _last_contact(sensing: Sensing | None) -> ContactDetection | None:
    """The contact detection of the newest B-scan the scan's sensing processed."""
    for owner in (getattr(sensing, "plant", None), getattr(sensing, "estimator", None)):
        detection = getattr(owner, "last_contact", None)
        if isinstance(detection, ContactDetection):
            return detection
    return None


class SupervisorPart(ControllerCore):
    """Watchdog, latches, E-stop, lease enforcement, holds and retraction."""

    def bridge_state(self) -> dict[str, Any]:
        presence = self.client.presence()
        hb = self.client.bridge_heartbeat.stats()
        status = self.client.status.latest()
        # The heartbeat watchdog (controller/bridge_watch.py) decides, on its own thread.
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
        self.stop_home(f"the control lease: {reason}")  # a motion home stops, holding

    def estop(self, reason: str = "E-stop pressed by the operator") -> None:
        """Stop the robot now: the bridge latches its E-stop; a running scan ends in fault.

        The E-stop goes to the bridge from the caller's thread, before anything else; the
        control thread then ends the scan (it sends nothing while the E-stop is engaged), woken
        from its wait for the next B-scan rather than at it.
        """
        self.client.estop(True, reason)
        with self._lock:
            self._estop_engaged = True
        if self.client.bscans is not None:
            self.client.bscans.wake()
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
            stepper.stall.restart()  # holding for the camera is no lack of progress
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
