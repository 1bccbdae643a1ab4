"""The robot as the service sees it: one long-lived bridge client, in real time.

:class:`LiveBridge` offers the scan the plant interface that the in-process twin and the
lock-step bridge offer ``sim run`` (:class:`~octscan.sim.twin_plant.TwinPlant`,
:class:`~octscan.sim.bridge_plant.BridgeSensorPlant`): the newest endoscope frame and B-scan,
the joint states by stamp, a command. Its :meth:`command` also paces the loop at the sensor rate:
after sending, it waits for the next B-scan (the OCT, 50 Hz, is the control clock, as in the
paper's experiment); a B-scan that does not come within ``stale_after_s`` raises
:class:`SensorStale`, and the loop holds.

:class:`LiveModelPlant` is ``perception.mode: model`` on a live robot: the probe pose from the
joint states through the kinematic model, the normal from the config, the contact state from
the B-scans (Section VI-B) -- never the twin's ground truth, which a real robot does not have.
The ground truth, when a twin sends it, is used for the metrics only.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import NewestTaker
from octscan.control.contact_state import ContactState
from octscan.errors import OctscanError
from octscan.perception.estimator import contact_settings, decode_bscan
from octscan.perception.joint_history import JointHistory
from octscan.perception.oct_contact import ContactDetection, ContactDetectorSettings, detect_contact
from octscan.scan.ground_truth import probe_from_truth
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Measurement
from octscan.types import FloatArray

FAULT_AFTER_S = 2.0
"""No B-scan for this long during a scan: it stops in fault (before that: hold and gap events)."""


OCT_STALE_PERIODS = 2
"""No B-scan for this many OCT periods: the OCT is stale (hold, and a gap event)."""


class SensorStale(OctscanError):
    """A sensor stopped sending: the loop holds the robot."""


class BridgeLost(SensorStale):
    """The bridge's heartbeat stopped (the service's watchdog said so) while a step waited."""


class StopNow(OctscanError):
    """The E-stop was engaged while a step waited for its B-scan: the step ends there."""


class LiveBridge:
    """Frames, B-scans, joint states and commands of one bridge, for one scan at a time."""

    def __init__(self, client: BridgeClient, joints: JointHistory, scenario: Scenario,
                 stale_after_s: float) -> None:  # fmt: skip
        self.client = client
        self.joints = joints
        self.scenario = scenario
        self.stale_after_s = stale_after_s
        frames, bscans = client.frames, client.bscans
        if frames is None or bscans is None:
            raise OctscanError("the service's bridge client must receive images")
        latest_frame, latest_bscan = frames.latest(), bscans.latest()
        # The newest of each, already there when the scan begins, counts as new.
        self._frames = NewestTaker(
            frames, -1 if latest_frame is None else latest_frame.header.seq - 1
        )
        self._bscans = NewestTaker(
            bscans, -1 if latest_bscan is None else latest_bscan.header.seq - 1
        )
        self.on_command: list[Callable[[int, FloatArray, FloatArray], None]] = []
        """Callbacks (seq, x, q) after each command is sent (the recorder)."""
        self.on_gap: list[Callable[[float], None]] = []
        """Callbacks (seconds without a B-scan so far) at each ``stale_after_s`` of silence."""
        self.fault_after_s = max(FAULT_AFTER_S, stale_after_s)
        self.joints_stale_after_s = scenario.config.service.bridge_lost_after_s
        """No joint state accepted this long, at a step: the scan stops (check_joint_state)."""
        self.bridge_lost: Callable[[], bool] = lambda: False
        """The service's heartbeat watchdog: a wait for a B-scan ends when it fires."""
        self.stop_now: Callable[[], bool] = lambda: False
        """The E-stop: a wait for a B-scan ends when it is engaged (:class:`StopNow`), woken by
        whoever engages it (``client.bscans.wake()``), not at the next B-scan."""
        self._lock = threading.Lock()

    def new_frame(self) -> msg.EndoscopeFrame | None:
        return self._frames.take()

    def new_bscan(self) -> msg.BScan | None:
        return self._bscans.take()

    def ground_truth(self) -> msg.GroundTruth | None:
        """The twin's ground truth (None from a real robot): for the metrics only."""
        return self.client.truth.latest()

    def wait_for_bscan(self, hold_x: FloatArray | None = None) -> None:
        """Block until a B-scan newer than the last one taken arrives (the control clock).

        While none comes the robot is held where it was sent (``hold_x`` re-sent each period, so
        that its watchdog does not trip on a late sensor); ``OCT_STALE_PERIODS`` periods without
        one are reported as a gap (:attr:`on_gap`), and again each ``stale_after_s`` it lasts;
        after ``fault_after_s`` the scan stops (:class:`SensorStale`).
        """
        bscans = self.client.bscans
        if bscans is None:
            raise SensorStale("the bridge client receives no B-scans")
        period_s = 1.0 / self.scenario.config.twin.oct_rate_hz
        waited_s, since_gap_s, reported = 0.0, 0.0, False
        while True:
            if self.stop_now():
                raise StopNow("E-stop engaged")
            if bscans.wait_for_seq(self._bscans.last_seq + 1, period_s, self.stop_now) is not None:
                self.check_joint_state()
                return
            if self.stop_now():
                raise StopNow("E-stop engaged")
            if self.bridge_lost():
                raise BridgeLost("the robot bridge was lost")
            waited_s += period_s
            since_gap_s += period_s
            if waited_s >= self.fault_after_s:
                raise SensorStale(f"no B-scan for {waited_s * 1e3:.0f} ms")
            if hold_x is not None:
                self.client.send_joint_command(hold_x)
            # OCT stale: the first gap event after OCT_STALE_PERIODS periods, then one each
            # stale_after_s while it lasts.
            due = since_gap_s >= self.stale_after_s
            if due or (not reported and waited_s >= OCT_STALE_PERIODS * period_s - 1e-9):
                reported, since_gap_s = True, 0.0
                for callback in self.on_gap:
                    callback(waited_s)

    def check_joint_state(self) -> None:
        """Raise :class:`SensorStale` when no joint state came for ``bridge_lost_after_s``.

        The measurements are then not the robot's (a stream that stopped, or one whose real
        messages are all refused after a forged one), and a scan must not go on moving the
        robot from them, exactly as with a stale OCT (``service.bridge_lost_after_s``).
        """
        joints = self.client.joints
        if not hasattr(joints, "age_s"):
            return  # a replay's client: its joint states come from the file, in its order
        age_s = joints.age_s()
        if age_s > self.joints_stale_after_s:
            raise SensorStale(
                f"no joint state accepted for {age_s * 1e3:.0f} ms: the joint-state stream is "
                f"stale ({joints.rejected_stale} refused as out of order)"
            )

    def command(self, q_cmd: FloatArray) -> None:
        """Send q_cmd as joints x, then wait for the next B-scan."""
        x = self.scenario.mapping.to_joints(np.asarray(q_cmd, dtype=float))
        seq = self.client.send_joint_command(x)
        for callback in self.on_command:
            callback(seq, x, q_cmd)
        self.wait_for_bscan(hold_x=x)

    def close(self) -> None:
        """The client outlives the scan: the service closes it."""


class LiveModelPlant(LiveBridge):
    """``perception.mode: model`` on a live robot (the :class:`~octscan.scan.sensing.Plant` API)."""

    moves_in_real_time = True
    """The robot passes through the configurations between two commands while the probe is
    seen (controller.Observation.passing_check)."""

    def __init__(self, client: BridgeClient, joints: JointHistory, scenario: Scenario,
                 stale_after_s: float) -> None:  # fmt: skip
        super().__init__(client, joints, scenario, stale_after_s)
        self._contact = ContactState.NO_OBJECT
        self._contact_settings: ContactDetectorSettings | None = None
        self.last_contact: ContactDetection | None = None
        """The newest B-scan's contact detection (the service reads its contact arc)."""
        self._snapshot: tuple[int, FloatArray] | None = None
        self.reads: dict[str, int | None] = {}
        """What the last measurement read: the joint state's stamp and the B-scan taken."""

    def q_measured(self) -> FloatArray:
        """The configuration of the joint state the last measurement read.

        One reading per step, so that every use in a step agrees and a replay can give back
        exactly that state.
        """
        snapshot = self._snapshot if self._snapshot is not None else self._read_joints()
        return self.scenario.mapping.to_configuration(snapshot[1])

    def _read_joints(self) -> tuple[int, FloatArray]:
        stamped = self.joints.latest_stamped()
        if stamped is None:
            raise SensorStale("no joint state from the bridge")
        self._snapshot = stamped
        return stamped

    def _contact_state(self) -> ContactState:
        scan = self.new_bscan()
        if scan is None:
            return self._contact
        if self._contact_settings is None:
            self._contact_settings = contact_settings(self.scenario.config, scan)
        self.last_contact = detect_contact(decode_bscan(scan), self._contact_settings)
        self._contact = self.last_contact.state
        return self._contact

    def measure(self) -> Measurement:
        sc = self.scenario
        stamp_ns, _ = self._read_joints()
        probe = sc.model.probe(self.q_measured())
        contact = self._contact_state()
        self.reads = {"joint_stamp_ns": stamp_ns, "bscan_seq": self._bscans.last_seq}
        # The metrics: the twin's ground truth when it sends one, else the estimate itself.
        gt = self.ground_truth()
        return Measurement(
            n=probe.n,
            s_px=probe.s_ck_px,
            contact=contact,
            gap_mm=math.nan if gt is None else (gt.gap_mm if gt.gap_mm < 1e8 else math.inf),
            truth=probe if gt is None else probe_from_truth(sc, gt),
            pushed_mm=0.0 if gt is None else gt.penetration_mm,
        )

    def true_q(self) -> FloatArray:
        return self.q_measured()

    def desired_in_image(self, t_d: FloatArray) -> FloatArray:
        q = self.q_measured()
        return self.scenario.camera.project(t_d - np.array([q[3], q[4], 0.0]))

    def normal_estimate(self) -> FloatArray:
        return self.scenario.plane.m
