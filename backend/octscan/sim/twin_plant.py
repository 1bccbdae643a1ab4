"""The digital twin in process, with its images: ``perception.mode: images`` without zenoh.

:class:`TwinPlant` runs the twin's :class:`~octscan.twin.simulator.TwinSimulator` — the true
robot with its model errors behind the joint servo — on the lock-step schedule that the bridge
uses (:func:`~octscan.twin.simulator.lockstep_ticks`), and keeps the protocol messages it would
publish: endoscope frames (encoded as ``twin.frame_encoding``), B-scans and the ground truth. The
images-mode loop reads the same messages from it as from a bridge over zenoh
(:class:`~octscan.sim.bridge_plant.BridgeSensorPlant`), so both transports run one code path.
"""

from __future__ import annotations

import numpy as np

from octscan.bridge import messages as msg
from octscan.config import Config
from octscan.perception.joint_history import JointHistory
from octscan.twin.simulator import NS, TwinSimulator, lockstep_ticks
from octscan.types import FloatArray


class TwinPlant:
    """The twin, ticked in process; one :meth:`command` is one control period."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.sim = TwinSimulator(config, name="octscan twin (in process)")
        self.sim.set_backend_alive(True)
        self.period_ns = round(config.twin.control_period_s * NS)
        self._command_seq = 0
        self._frame: msg.EndoscopeFrame | None = None
        self._frame_taken = True
        self._bscan: msg.BScan | None = None
        self._bscan_taken = True
        self.joints = JointHistory()
        """The motors' positions by stamp, as the bridge's JointState stream gives them."""
        self.joints.add(self.sim.sim_time_ns, self.sim.servo.x)
        # Run still, as a bridge's first steps do, until the first frame and B-scan are in.
        self._advance()
        while self._frame is None or self._bscan is None:
            self._advance()

    def _acquire_frame(self) -> None:
        snapshot = self.sim.truth()
        seq = self.sim.frame_seq + 1
        frame = self.sim.endoscope_frame(snapshot)
        frame.header = msg.Envelope(seq=seq, stamp_ns=self.sim.sim_time_ns)
        self.sim.frame_seq = seq
        self._frame, self._frame_taken = frame, False

    def _acquire_bscan(self) -> None:
        scan = self.sim.bscan(self.sim.truth())
        seq = self.sim.bscan_seq + 1
        scan.header = msg.Envelope(seq=seq, stamp_ns=self.sim.sim_time_ns)
        self.sim.bscan_seq = seq
        self._bscan, self._bscan_taken = scan, False

    def command(self, q_cmd: FloatArray) -> None:
        """Send q_cmd as joints and run the twin for one control period."""
        x = self.sim.scenario.mapping.to_joints(np.asarray(q_cmd, dtype=float))
        self.sim.command(
            msg.JointCommand(
                header=msg.Envelope(seq=self._command_seq, stamp_ns=self.sim.sim_time_ns),
                position=x,
                velocity_limit=np.zeros(5),
            )
        )
        self._command_seq += 1
        self._advance()

    def _advance(self) -> None:
        for tick in lockstep_ticks(self.sim.sim_time_ns, self.period_ns, self.config.twin):
            self.sim.tick(tick.dt_ns / NS)
            self.joints.add(self.sim.sim_time_ns, self.sim.servo.x)
            if tick.frame:
                self._acquire_frame()
            if tick.bscan:
                self._acquire_bscan()

    def new_frame(self) -> msg.EndoscopeFrame | None:
        """The newest endoscope frame if it arrived since the last call, else None."""
        if self._frame_taken:
            return None
        self._frame_taken = True
        return self._frame

    def new_bscan(self) -> msg.BScan | None:
        """The newest B-scan if it arrived since the last call, else None."""
        if self._bscan_taken:
            return None
        self._bscan_taken = True
        return self._bscan

    def ground_truth(self) -> msg.GroundTruth:
        return self.sim.truth_message()

    def close(self) -> None:
        """Nothing to release in process."""
