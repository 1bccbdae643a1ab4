"""What the controller says each step: telemetry, and the overlay the endoscope view draws.

Both go to :class:`~octscan.controller.streams.Latest` holders that the loop publishes into and
never waits on; the zenoh server (:mod:`octscan.controller.server`) carries them to the web
process, which fans them out to the browsers.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from octscan.control.algorithm1 import Mode
from octscan.controller.core import ControllerCore
from octscan.controller.scans import Scan, ScanState, jsonable
from octscan.controller.stillness import why_still
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.result import TIMELINE_COLUMNS
from octscan.scan.sensing import ModelSensing
from octscan.types import FloatArray

CONSTRAINT_NAMES = ("visibility_u", "visibility_v", "alpha", "beta", "d", "q_x", "q_y", "push")
"""The rows of the QP's A (octscan.control.qp): eq. (20)'s two rows, the bounds of Delta q, then
the push bound (control.max_push_mm) when set."""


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


class TelemetryPart(ControllerCore):
    """The loop rate, the idle and the scan telemetry, the overlay."""

    def loop_rate_hz(self) -> float:
        now = time.monotonic()
        with self._lock:
            return sum(1 for t in self._loop_times if t >= now - 1.0) / 1.0

    def _publish_idle(self, alive: bool) -> None:
        """No scan running: the robot's q, why it is still, the path where it lies now."""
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
        elif last is not None and last.state is ScanState.STALLED:
            still = f"scan stalled ({last.reason}): Home goes back to the start"
        else:
            still = "no scan running"
        homing = self.homing()
        self.telemetry.publish(jsonable({
            "time_s": time.time(), "scan_id": None, "mode": "homing" if homing else "idle",
            "bridge_alive": alive, "home": self.home_info(),
            "q": None if q is None else q.tolist(), "loop_hz": self.loop_rate_hz(),
            "scan_state": None if last is None else last.state.value,
            "scan_reason": None if last is None else last.reason,
            "last_scan_id": None if last is None else last.id,
            "estop_engaged": estop, "why_still": None if homing else still,
            "fault_latched": latched,
        }))  # fmt: skip
        path = self._path
        if path is not None and q is not None:
            px = path_in_image(self.base.camera, path.axis_c0_mm, q).tolist()
            self.overlay.publish({"path_px": px, "k": None, "probe_px": None, "covered": None})

    def _publish(self, scan: Scan, row: dict[str, Any] | None, still: str | None = None) -> None:
        stepper = scan.stepper
        if stepper is None:
            return
        model = stepper.sensing.model(stepper.q_cmd)  # once per step: the 3D view and the arrow
        out = stepper.last
        sensing = scan.sensing
        k = int(stepper.progress.k)
        points = len(scan.live_path.axis_c0_mm)
        thresholds = scan.scenario.thresholds
        telemetry: dict[str, Any] = {
            "time_s": time.time(), "scan_id": scan.id, "mode": scan.state.value,
            "bridge_alive": self._bridge_alive, "k": k, "path_points": points,
            "loop_hz": self.loop_rate_hz(), "q": stepper.q_cmd.tolist(),
            "q_model": model.q.tolist(),  # the estimate (the 3D view)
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
        self.telemetry.publish(jsonable(telemetry))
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
            sensed = stepper.sensed
            reached = stepper.progress.reached
            self.overlay.publish(jsonable({  # arrays: converted in one pass each
                "path_px": np.asarray(path_px), "k": k, "probe_px": sensed.s_px,
                "probe_n": sensed.n, "covered": np.asarray(reached, dtype=bool),
                "probe_tip_px": _direction_tip_px(
                    scan.scenario.camera, model.t_ck_oct,
                    sensed.n, sensed.s_px,
                ).tolist(),
            }))  # fmt: skip
