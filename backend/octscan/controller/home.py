"""Home: back to the start configuration after a stall or a fault (``POST /api/home``).

The request (:meth:`HomePart.home`) only checks and sets a flag; the motion runs on the loop
thread, one step per sensor period like a scan's, each step's command sent to the bridge and the
next B-scan waited for: the lift off the tissue along m, then the return to ``robot.q_initial``
(:class:`~octscan.control.home_motion.HomeMotion`, every step within ``robot.dq_max``). It is
refused while a scan runs, with the E-stop engaged or a fault latched; it needs the control lease
(it stops, holding, when the lease goes) and stops at once on an E-stop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from octscan.control.home_motion import HomeMotion, lift_configuration
from octscan.controller.core import ControllerCore
from octscan.controller.scans import FINAL_STATES, RequestRefused, jsonable
from octscan.types import FloatArray

HOME_SETTLE_S = 2.0
"""After the last command, how long the joints may take to reach q_initial (the servo's lag)."""
HOME_TOL_OF_STEP = 0.05
"""Arrived: every joint within this fraction of its per-step bound ``robot.dq_max`` of q_initial
(0.008 rad, 0.1 mm by default)."""

HOME_MOVING = ("starting", "lifting", "returning", "settling")
HOME_FINAL = ("done", "stopped")


@dataclass
class Home:
    """One motion home: its state, its plan, how it ended."""

    state: str = "starting"
    reason: str = ""
    started_at_s: float = field(default_factory=time.time)
    ended_at_s: float | None = None
    motion: HomeMotion | None = None
    steps: int = 0
    q_start: FloatArray | None = None
    q_target: FloatArray | None = None
    q_error: FloatArray | None = None
    """|q measured - q_initial| per joint at the end."""
    settle_deadline_s: float | None = None
    stop_requested: str = ""

    def info(self) -> dict[str, Any]:
        motion = self.motion
        return dict(jsonable({
            "state": self.state, "reason": self.reason,
            "started_at_s": self.started_at_s, "ended_at_s": self.ended_at_s,
            "steps": self.steps, "steps_left": None if motion is None else motion.steps_left(),
            "q_start": None if self.q_start is None else self.q_start.tolist(),
            "q_target": None if self.q_target is None else self.q_target.tolist(),
            "q_error": None if self.q_error is None else self.q_error.tolist(),
        }))  # fmt: skip


class HomePart(ControllerCore):
    """The home request and its motion on the loop thread."""

    _home: Home | None

    def home(self) -> Home:
        """Start the motion home (RequestRefused while a scan runs, an E-stop, a latch)."""
        with self._lock:
            scan = self._active
            if scan is not None and scan.state not in FINAL_STATES:
                raise RequestRefused(f"scan {scan.id} is running: abort it before going home")
            if self.homing():
                raise RequestRefused("the robot is already going home")
            if self.estop_engaged():
                raise RequestRefused("the E-stop is engaged: reset it first (/api/estop/reset)")
            if self.latched() is not None:
                raise RequestRefused(
                    "a fault is latched: an operator must acknowledge it (POST /api/fault/ack)"
                )
            if not self.bridge_state()["alive"]:
                raise RequestRefused("the robot bridge is not connected", 503)
            if self.joints.latest() is None:
                raise RequestRefused("no joint state from the bridge yet", 503)
            if self.lease.holder() is None:
                raise RequestRefused(f"{self.lease.free_reason()}: take control first")
            home = self._home = Home(q_target=self.base.q_initial.copy())
        self.event("home", "going home: lift off the tissue, then back to q_initial")
        return home

    def homing(self) -> bool:
        home = self._home
        return home is not None and home.state in HOME_MOVING

    def home_info(self) -> dict[str, Any] | None:
        home = self._home
        return None if home is None else home.info()

    def stop_home(self, reason: str) -> None:
        """End a running motion home where it is (the loop holds the robot there)."""
        home = self._home
        if home is not None and home.state in HOME_MOVING:
            home.stop_requested = reason

    def _home_end(self, home: Home, state: str, reason: str, hold: bool = True) -> None:
        if hold:
            self.client.hold(f"home {state}")
        x = self.joints.latest()
        if x is not None and home.q_target is not None:
            home.q_error = np.abs(self.base.mapping.to_configuration(x) - home.q_target)
        home.reason = reason
        home.ended_at_s = time.time()
        home.state = state
        self.event("home", f"home {state}: {reason}")

    def _home_tick(self, home: Home) -> None:
        """One period of the motion home, on the loop thread."""
        if self.estop_engaged():  # nothing is sent while the E-stop is engaged
            self._home_end(home, "stopped", "E-stop engaged", hold=False)
            return
        stop = home.stop_requested or (
            "the robot bridge was lost" if not self.bridge_state()["alive"] else ""
        )
        if not stop and self.lease.holder() is None:
            stop = self.lease.free_reason()
        elif not stop and self.lease.enable_lost():
            stop = f"the console's enable signal stopped for over {self.lease.enable_timeout_s:g} s"
        if stop:
            self._home_end(home, "stopped", stop)
            return
        base = self.base
        x = self.joints.latest()
        q_now = None if x is None else base.mapping.to_configuration(x)
        if home.motion is None:
            if q_now is None:
                self._home_end(home, "stopped", "no joint state from the bridge")
                return
            limits = base.controller.limits
            q_lift = lift_configuration(q_now, base.model.probe(q_now).J_ins, base.plane.m,
                                        self.config.control.home_lift_mm,
                                        limits.q_min, limits.q_max)  # fmt: skip
            home.q_start = q_now
            home.motion = HomeMotion(q_now, q_lift, base.q_initial, limits.dq_max)
        motion = home.motion
        q_cmd = motion.next()
        if q_cmd is not None:
            home.state = "lifting" if motion.leg == 0 else "returning"
            home.steps += 1
        else:
            q_cmd = base.q_initial
            tol = HOME_TOL_OF_STEP * base.controller.limits.dq_max
            now = time.monotonic()
            if home.settle_deadline_s is None:
                home.state, home.settle_deadline_s = "settling", now + HOME_SETTLE_S
            if q_now is not None and np.all(np.abs(q_now - base.q_initial) <= tol):
                self._home_end(home, "done", f"at q_initial after {home.steps} steps")
                return
            if now >= home.settle_deadline_s:
                off = "?" if q_now is None else f"{np.max(np.abs(q_now - base.q_initial)):.3g}"
                self._home_end(home, "stopped",
                               f"the joints did not reach q_initial within {HOME_SETTLE_S:g} s "
                               f"(off by {off})")  # fmt: skip
                return
        self.client.send_joint_command(base.mapping.to_joints(q_cmd))
        self._wait_period()
