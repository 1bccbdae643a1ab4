"""The digital twin's physics and robot-side safety, without any I/O.

:class:`TwinSimulator` holds the true robot — the kinematics of the core with the configured
model errors (backlash on the tendon-driven joints, errors on the instrument's lengths, on J_c and
on the camera intrinsics) — behind a rate-limited joint position controller, and produces the
protocol's messages: joint states, endoscope frames, B-scans, status, faults and ground truth.
Robot-side safety as a real controller has it: joint limits enforced, a command watchdog (no
valid command for ``twin.watchdog_s`` -> hold), E-stop -> stop and refuse motion until reset,
and the command-loss latch of protocol minor 1 (commanded, then no command for
``twin.command_latch_s`` -> ``command_timeout``, refusing motion until a ``FaultAck``; a ``Hold``
ends commanding on purpose).

The bridge process (:mod:`octscan.twin.bridge_sim`) only schedules it (real time or lock-step)
and moves its messages over zenoh.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from octscan.bridge import cdr
from octscan.bridge import messages as msg
from octscan.config import Config, TwinConfig
from octscan.kinematics.instrument import InstrumentGeometry
from octscan.kinematics.robot import RobotModel
from octscan.scan.scenario import Scenario, build_scenario
from octscan.twin.joint_control import JointServo
from octscan.twin.sensor_cache import LastValue, array_key, render_is_deterministic
from octscan.twin.sensors import (  # re-exported: imported from here by others
    TruthSnapshot,
    TwinSensors,
    bscan_settings,
    encode_image,
    render_settings,
)
from octscan.types import FloatArray
from octscan.world.contact_model import contact_state, oct_gap_mm, rest_on_surface
from octscan.world.model_errors import model_errors, true_camera
from octscan.world.true_robot import TrueRobot, rotated_scaled_jc

NS = 1_000_000_000

__all__ = [
    "NS", "Tick", "lockstep_ticks", "joint_limits", "true_camera", "Counters",
    "MARKER_OFFSETS_FROM_LENS_MM", "TwinSimulator",
    # Re-exported from octscan.twin.sensors.
    "TruthSnapshot", "bscan_settings", "encode_image", "render_settings",
]  # fmt: skip


@dataclass(frozen=True)
class Tick:
    """One period of the twin's joint loop in simulated time, and what falls due at its end."""

    dt_ns: int
    end_ns: int
    frame: bool
    """A camera period boundary was crossed: take an endoscope frame."""
    bscan: bool
    state: bool
    """A state period boundary was crossed (before the very end of the advance)."""


def lockstep_ticks(start_ns: int, advance_ns: int, twin: TwinConfig) -> Iterator[Tick]:
    """The joint-loop periods over ``advance_ns`` from ``start_ns`` and the sensors due in each.

    Sensors sample at multiples of their period of simulated time, so a frame or B-scan stream
    keeps its rate whatever the step size; the bridge and the in-process twin share this schedule.
    """
    joint_dt_ns = round(NS / twin.joint_rate_hz)
    frame_ns = round(NS / twin.camera_rate_hz)
    bscan_ns = round(NS / twin.oct_rate_hz)
    state_ns = round(NS / twin.state_rate_hz)
    now, end = start_ns, start_ns + advance_ns
    while now < end:
        dt = min(joint_dt_ns, end - now)
        before, now = now, now + dt
        yield Tick(
            dt_ns=dt,
            end_ns=now,
            frame=now // frame_ns != before // frame_ns,
            bscan=now // bscan_ns != before // bscan_ns,
            state=now // state_ns != before // state_ns and now < end,
        )


def joint_limits(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """Joint-space limits x_min, x_max from the configuration limits q_min, q_max.

    Rotation, bending and insertion map one to one; the endoscope tendons get the bounding box of
    the camera-translation box mapped through J_c[:2]^-1.
    """
    lim = scenario.controller.limits
    m = scenario.mapping
    corners = np.array(
        [[qx, qy] for qx in (lim.q_min[3], lim.q_max[3]) for qy in (lim.q_min[4], lim.q_max[4])]
    )
    tendons = np.linalg.solve(np.asarray(m.J_c)[:2, :], corners.T).T
    r = m.bending_tendon_offset_mm
    x_min = np.array([lim.q_min[0], r * lim.q_min[1], lim.q_min[2], *tendons.min(axis=0)])
    x_max = np.array([lim.q_max[0], r * lim.q_max[1], lim.q_max[2], *tendons.max(axis=0)])
    return x_min, x_max


@dataclass
class Counters:
    """What the bridge status reports (shared/octscan_msgs/msg/BridgeStatus.msg)."""

    commands_accepted: int = 0
    rejected_malformed: int = 0
    rejected_version: int = 0
    rejected_nonfinite: int = 0
    rejected_estop: int = 0
    rejected_stale: int = 0
    clamped_to_limits: int = 0
    watchdog_trips: int = 0


MARKER_OFFSETS_FROM_LENS_MM = (0.0, 25.0)
"""Marker 0 at the lens, marker 1 25 mm behind it on the probe (Section VI-A)."""


class TwinSimulator(TwinSensors):
    """True robot + joint servo + safety + sensors of the digital twin."""

    def __init__(self, config: Config, name: str = "twin") -> None:
        self.config = config
        self.name = name
        self.scenario = build_scenario(config)
        sc = self.scenario
        e = model_errors(config)
        self.model_errors = e
        nominal = sc.model.instrument
        self.true_camera = true_camera(config)
        self.true_model = RobotModel(
            camera=self.true_camera,
            instrument=InstrumentGeometry(
                nominal.bending_length_mm + e.bending_length_error_mm,
                nominal.probe_length_mm + e.probe_length_error_mm,
            ),
            t_ck_ch=sc.model.t_ck_ch,
            R_ck_ch=sc.model.R_ck_ch,
        )
        self.robot = TrueRobot(
            self.true_model,
            sc.mapping,
            rotated_scaled_jc(sc.mapping.J_c, e.jc_scale_error, e.jc_rotation_error_deg),
            sc.q_initial,
            e.backlash_bending_tendon_mm,
            e.backlash_endoscope_tendon_mm,
        )
        x_min, x_max = joint_limits(sc)
        self.servo = JointServo(
            sc.mapping.to_joints(sc.q_initial), x_min, x_max, np.array(config.twin.joint_speed_max)
        )
        self.robot.set_motors(self.servo.x)
        self.sim_time_ns = 0
        self.counters = Counters()
        self.estop_engaged = False
        self.backend_alive = False
        self.holding = True
        """No command yet, watchdog, or the backend gone: the joints hold."""
        self.commanded = False
        """A command was accepted and no Hold, E-stop or latch has ended it: the command-loss
        latch runs (shared/PROTOCOL.md section 6)."""
        self.latched: dict[str, str] = {}
        """Latched faults (STATE_FAULT): code -> message; commands refused until a FaultAck."""
        self.last_command_seq = -1
        self.last_command_stamp_ns = -(2**62)
        self._last_command_time_ns: int | None = None
        self.faults: list[msg.Fault] = []
        """Fault events not yet published (the bridge drains them)."""
        self.active_faults: set[str] = set()
        self._last_rejection_event_ns = -NS
        seeds = np.random.SeedSequence(config.sim.seed).spawn(2)
        self.render_rng = np.random.default_rng(seeds[0])
        self.oct_rng = np.random.default_rng(seeds[1])
        self.frame_seq = -1
        """header.seq of the latest published frame (-1 before the first); set by the bridge."""
        self.bscan_seq = -1
        self.last_visible = np.ones(2)
        self.render_settings = render_settings(config)
        self._bscan_settings = bscan_settings(config)
        # Unchanged true state, unchanged truth and image: reuse them (twin/sensor_cache.py).
        self._truth_memo = LastValue()
        self._frame_memo = LastValue() if render_is_deterministic(self.render_settings) else None

    # -- commands and safety ------------------------------------------------------------------
    def _raise(self, code: str, severity: int, active: bool, text: str) -> None:
        if code == "command_rejected":
            # An event, not a condition: at most one per second (the counters have the rest),
            # so that a flood of garbage does not become a flood of faults.
            if self.sim_time_ns - self._last_rejection_event_ns < NS:
                return
            self._last_rejection_event_ns = self.sim_time_ns
        if active:
            self.active_faults.add(code)
        else:
            self.active_faults.discard(code)
        self.faults.append(msg.Fault(code=code, severity=severity, active=active, message=text))

    def reject_malformed(self, why: str) -> None:
        self.counters.rejected_malformed += 1
        self._raise("command_rejected", msg.Fault.SEVERITY_WARNING, False, f"malformed: {why}")

    def reject_version(self, why: str) -> None:
        self.counters.rejected_version += 1
        self._raise("command_rejected", msg.Fault.SEVERITY_WARNING, False, f"version: {why}")

    def receive_command(self, key_version: int | None, payload: bytes) -> msg.JointCommand | None:
        """A JointCommand payload as it arrived on a key of ``key_version``.

        The checks run in the order of shared/PROTOCOL.md section 4: key version, decoding,
        header version, then :meth:`command`'s. Returns the decoded command (accepted or not),
        None when it could not be read.
        """
        if key_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"JointCommand on a v{key_version} key")
            return None
        try:
            cmd = cdr.decode(msg.JointCommand, payload)
        except cdr.ProtocolError as exc:
            self.reject_malformed(str(exc))
            return None
        self.command(cmd)
        return cmd

    def _readable_estop(
        self, key_version: int | None, payload: bytes, key: str
    ) -> msg.EStop | None:
        """The EStop in ``payload``, or None once an unreadable one has engaged the stop.

        Stopping is always safe, so an E-stop on another version's key, one that cannot be
        decoded, or one of another header version engages the stop, and is counted as rejected.
        """
        if key_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"E-stop on a v{key_version} {key} key")
            self.estop(True, f"E-stop on a v{key_version} key")
            return None
        try:
            e = cdr.decode(msg.EStop, payload)
        except cdr.ProtocolError as exc:
            self.reject_malformed(f"E-stop on {key}: {exc}")
            self.estop(True, "unreadable E-stop message")
            return None
        if e.header.protocol_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"E-stop protocol_version {e.header.protocol_version}")
            self.estop(True, "E-stop of another protocol version")
            return None
        return e

    def receive_estop(self, key_version: int | None, payload: bytes) -> None:
        """An EStop payload on ``cmd/estop``: only a readable v1 message may reset."""
        e = self._readable_estop(key_version, payload, "cmd/estop")
        if e is not None:
            self.estop(e.engage, e.reason)

    def receive_stop(self, key_version: int | None, payload: bytes) -> None:
        """An EStop on ``cmd/stop`` (minor 2): it engages whatever it says; a reset is refused.

        A watcher (the web process) may stop the robot but never start it again: only
        ``cmd/estop`` (the controller's key under access control) resets.
        """
        e = self._readable_estop(key_version, payload, "cmd/stop")
        if e is None:
            return
        if not e.engage:
            self.reject_malformed("an E-stop reset on cmd/stop (only cmd/estop resets)")
            return
        self.estop(True, e.reason)

    def command(self, cmd: msg.JointCommand) -> bool:
        """Apply a decoded JointCommand; returns whether it was accepted."""
        c = self.counters
        if cmd.header.protocol_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"protocol_version {cmd.header.protocol_version}")
            return False
        position = np.asarray(cmd.position, dtype=float)
        speed = np.asarray(cmd.velocity_limit, dtype=float)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(speed))):
            c.rejected_nonfinite += 1
            self._raise(
                "command_rejected", msg.Fault.SEVERITY_WARNING, False, "non-finite value in command"
            )
            return False
        if np.any(speed < 0):
            self.reject_malformed("negative velocity_limit")
            return False
        if self.estop_engaged or self.latched:
            c.rejected_estop += 1
            if self.latched and not self.estop_engaged:
                codes = ", ".join(sorted(self.latched))
                self._raise("command_rejected", msg.Fault.SEVERITY_WARNING, False,
                            f"latched {codes}: acknowledge first")  # fmt: skip
            return False
        # seq 0 with a newer stamp starts a new sequence: a restarted backend whose first
        # commands arrive before its liveliness token does (shared/PROTOCOL.md section 4).
        restart = cmd.header.seq == 0 and cmd.header.stamp_ns > self.last_command_stamp_ns
        if not restart and (
            cmd.header.seq <= self.last_command_seq
            or cmd.header.stamp_ns < self.last_command_stamp_ns
        ):
            c.rejected_stale += 1
            return False
        if self.servo.set_target(position, speed):
            c.clamped_to_limits += 1
        c.commands_accepted += 1
        self.last_command_seq = cmd.header.seq
        self.last_command_stamp_ns = cmd.header.stamp_ns
        self._last_command_time_ns = self.sim_time_ns
        if self.holding and "watchdog_hold" in self.active_faults:
            self._raise("watchdog_hold", msg.Fault.SEVERITY_WARNING, False, "commands resumed")
        self.holding = False
        self.commanded = True
        return True

    def _decoded(self, kind: type[Any], key_version: int | None, payload: bytes) -> Any:
        """Checks 1-3 of shared/PROTOCOL.md section 4: the message, or None (counted)."""
        if key_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"{kind.MSG} on a v{key_version} key")
            return None
        try:
            m = cdr.decode(kind, payload)
        except cdr.ProtocolError as exc:
            self.reject_malformed(f"{kind.MSG}: {exc}")
            return None
        if m.header.protocol_version != msg.PROTOCOL_VERSION:
            self.reject_version(f"{kind.MSG} protocol_version {m.header.protocol_version}")
            return None
        return m

    def receive_hold(self, key_version: int | None, payload: bytes) -> None:
        """A Hold payload (minor 1): stop following on purpose; no watchdog, no latch."""
        hold = self._decoded(msg.Hold, key_version, payload)
        if hold is None:
            return
        if not self.holding:
            self.servo.hold()
        self.holding = True
        self.commanded = False
        self._last_command_time_ns = None
        if "watchdog_hold" in self.active_faults:
            self._raise("watchdog_hold", msg.Fault.SEVERITY_INFO, False,
                        f"hold requested: {hold.reason}".strip())  # fmt: skip

    def receive_ack(self, key_version: int | None, payload: bytes) -> list[str]:
        """A FaultAck payload (minor 1): clear latched faults; returns the codes cleared."""
        ack = self._decoded(msg.FaultAck, key_version, payload)
        if ack is None:
            return []
        codes = [code for code in sorted(self.latched) if ack.code in ("", code)]
        who = ack.operator or "the operator"
        for code in codes:
            del self.latched[code]
            self._raise(code, msg.Fault.SEVERITY_INFO, False, f"acknowledged by {who}")
        if codes:
            # As after an E-stop reset: nothing moves until a fresh command arrives.
            self.holding = True
            self.commanded = False
            self._last_command_time_ns = None
        return codes

    def latch(self, code: str, text: str) -> None:
        """A latched fault: stop, refuse commands until acknowledged (STATE_FAULT)."""
        self.servo.hold()
        self.holding = True
        self.commanded = False
        self.latched[code] = text
        self._raise(code, msg.Fault.SEVERITY_ERROR, True, text)

    def estop(self, engage: bool, reason: str = "") -> None:
        if engage and not self.estop_engaged:
            self.estop_engaged = True
            self.commanded = False
            self.servo.hold()
            self._raise(
                "estop", msg.Fault.SEVERITY_ERROR, True, f"E-stop engaged: {reason}".strip()
            )
        elif not engage and self.estop_engaged:
            self.estop_engaged = False
            # After a reset nothing moves until a fresh command arrives.
            self.holding = True
            self._last_command_time_ns = None
            self._raise("estop", msg.Fault.SEVERITY_INFO, False, "E-stop reset")

    def set_backend_alive(self, alive: bool) -> None:
        if self.backend_alive and not alive:
            if self.holding:  # already still: only say so
                self._raise("backend_lost", msg.Fault.SEVERITY_WARNING, True, "the backend is gone")
            else:
                self._hold("backend_lost", "the backend is gone: holding position")
        if alive and not self.backend_alive:
            # A (re)started backend numbers its commands from 0 again.
            self.last_command_seq = -1
            self.last_command_stamp_ns = -(2**62)
            if "backend_lost" in self.active_faults:
                self._raise("backend_lost", msg.Fault.SEVERITY_INFO, False, "backend back")
        self.backend_alive = alive

    def _hold(self, code: str, text: str) -> None:
        if not self.holding:
            self.servo.hold()
            self.holding = True
            self.counters.watchdog_trips += code == "watchdog_hold"
            self._raise(code, msg.Fault.SEVERITY_WARNING, True, text)

    # -- time ---------------------------------------------------------------------------------
    def tick(self, dt_s: float) -> None:
        """One period of the joint loop: watchdog, drives, true robot."""
        self.sim_time_ns += round(dt_s * NS)
        last = self._last_command_time_ns
        watchdog_ns = round(self.config.twin.watchdog_s * NS)
        expired = last is not None and self.sim_time_ns - last > watchdog_ns
        if expired and not self.holding and not self.estop_engaged:
            self._hold(
                "watchdog_hold",
                f"no valid command for {self.config.twin.watchdog_s * 1e3:g} ms: holding",
            )
        latch_ns = round(self.config.twin.command_latch_s * NS)
        if (
            self.commanded
            and not self.estop_engaged
            and last is not None
            and self.sim_time_ns - last > latch_ns
        ):
            self.latch(
                "command_timeout",
                f"no command for {self.config.twin.command_latch_s * 1e3:g} ms while commanded:"
                " latched; acknowledge (FaultAck) before moving",
            )
        if self.estop_engaged or self.holding:
            self.servo.hold()
        if self.servo.tick(dt_s):  # joints still: the robot (and its backlash) is unchanged
            self.robot.set_motors(self.servo.x)

    # -- ground truth -------------------------------------------------------------------------
    def truth(self) -> TruthSnapshot:
        q = self.robot.q
        key = array_key(q)
        t = self._truth_memo.get(key)
        if t is None:
            t = self._compute_truth(q)
            self._truth_memo.put(key, t)
        # The geometry is shared with the memo (read only); q and the visibility are the caller's.
        return replace(t, q_true=q.copy(), marker_visible_fraction=self.last_visible.copy())

    def _compute_truth(self, q: FloatArray) -> TruthSnapshot:
        sc = self.scenario
        raw = self.robot.probe()
        sheath = self.config.robot.sheath_radius_mm
        rigid = self.config.sim.tissue == "rigid"
        probe = rest_on_surface(raw, sc.plane, sheath, self.true_camera)[0] if rigid else raw
        gap = oct_gap_mm(probe.t_c0_oct, probe.n, sc.plane, sheath)
        penetration = 0.0 if rigid else max(0.0, -gap)
        camera = np.array([q[3], q[4], 0.0])
        lens_sigma = self.true_model.instrument.lens_sigma_mm
        R = self.true_model.frame_ck(q[:3], lens_sigma)
        uv = np.zeros(4)
        lift = probe.t_c0_oct - raw.t_c0_oct  # the rigid tissue's deflection, else 0
        for i, offset in enumerate(MARKER_OFFSETS_FROM_LENS_MM):
            point, _ = self.true_model.point_ck(q[:3], lens_sigma - offset)
            uv[2 * i : 2 * i + 2] = self.true_camera.project(point + lift)
        return TruthSnapshot(
            q_true=q.copy(),
            probe=probe,
            R_c0_oct=R,
            camera_position_c0_mm=camera,
            gap_mm=gap,
            penetration_mm=penetration,
            contact=contact_state(gap, self.config.oct.perception_depth_mm),
            marker_uv_px=uv,
            marker_visible_fraction=self.last_visible.copy(),
        )

    def truth_message(self, t: TruthSnapshot | None = None) -> msg.GroundTruth:
        t = self.truth() if t is None else t
        sc = self.scenario
        return msg.GroundTruth(
            q_true=t.q_true,
            probe_position_c0_mm=t.probe.t_c0_oct,
            probe_rotation_c0=t.R_c0_oct.ravel(),
            camera_position_c0_mm=t.camera_position_c0_mm,
            tissue_normal_c0=sc.plane.m,
            tissue_point_c0_mm=sc.plane.point_mm,
            gap_mm=t.gap_mm if math.isfinite(t.gap_mm) else 1e9,
            penetration_mm=t.penetration_mm,
            contact_state=int(t.contact),
            marker_uv_px=t.marker_uv_px,
            marker_visible_fraction=t.marker_visible_fraction,
            frame_seq=max(self.frame_seq, 0),
            bscan_seq=max(self.bscan_seq, 0),
        )

    # -- messages -----------------------------------------------------------------------------
    def motion(self) -> int:
        if self.estop_engaged or self.latched:
            return msg.JointState.MOTION_STOPPED
        return msg.JointState.MOTION_HOLDING if self.holding else msg.JointState.MOTION_FOLLOWING

    def joint_state(self) -> msg.JointState:
        return msg.JointState(
            position=self.servo.x.copy(),
            velocity=self.servo.velocity.copy(),
            target=self.servo.target.copy(),
            last_command_seq=self.last_command_seq,
            motion=self.motion(),
        )

    def state_code(self) -> int:
        if self.estop_engaged:
            return msg.BridgeStatus.STATE_ESTOP
        if self.latched:
            return msg.BridgeStatus.STATE_FAULT
        if self.holding:
            return msg.BridgeStatus.STATE_HOLDING
        return msg.BridgeStatus.STATE_OK

    def status(self, time_mode: str, rates_hz: tuple[float, float, float]) -> msg.BridgeStatus:
        return msg.BridgeStatus(
            bridge_name=self.name,
            time_mode=time_mode,
            state=self.state_code(),
            backend_alive=self.backend_alive,
            sim_time_ns=self.sim_time_ns,
            **dataclasses.asdict(self.counters),
            joint_loop_hz=rates_hz[0],
            camera_hz=rates_hz[1],
            oct_hz=rates_hz[2],
            active_faults=tuple(sorted(self.active_faults)),
        )
