"""The simulated robot: what really happens to a commanded configuration.

The controller commands q; the mapping module turns it into joints x (Fig. 3). The true robot
applies x through backlash on the tendon-driven joints (the bending tendon and the endoscope's
two tendon pairs) and moves its camera with its own J_c, which may differ from the controller's.
Its instrument geometry may differ from the model too.
"""

from __future__ import annotations

import math

import numpy as np

from octscan.kinematics.mapping import JointMapping
from octscan.kinematics.robot import ProbeKinematics, RobotModel
from octscan.types import FloatArray
from octscan.world.disturbance import Backlash


def rotated_scaled_jc(J_c: FloatArray, scale: float, rotation_deg: float) -> FloatArray:
    """J_c scaled and rotated about the optical axis: the true J_c of a mis-calibrated scope."""
    r = math.radians(rotation_deg)
    rot = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0, 0, 1.0]])
    return scale * rot @ J_c


class TrueRobot:
    """Joint-space state of the simulated robot and its true kinematics."""

    def __init__(
        self,
        model: RobotModel,
        mapping: JointMapping,
        true_J_c: FloatArray,
        q_initial: FloatArray,
        backlash_bending_tendon_mm: float = 0.0,
        backlash_endoscope_tendon_mm: float = 0.0,
    ) -> None:
        self.model = model
        self.mapping = mapping
        self.true_J_c = np.asarray(true_J_c, dtype=float)
        x0 = mapping.to_joints(q_initial)
        self._backlash = [
            Backlash(backlash_bending_tendon_mm, x0[1]),
            Backlash(backlash_endoscope_tendon_mm, x0[3]),
            Backlash(backlash_endoscope_tendon_mm, x0[4]),
        ]
        self.x = x0.copy()
        self.q = self._configuration(self.x)

    def _configuration(self, x: FloatArray) -> FloatArray:
        t_cam = self.true_J_c @ x[3:5]
        return np.array(
            [x[0], x[1] / self.mapping.bending_tendon_offset_mm, x[2], t_cam[0], t_cam[1]]
        )

    def command(self, q_cmd: FloatArray) -> None:
        """Move to the joints of ``q_cmd`` (low-level position control reaches them each step)."""
        self.set_motors(self.mapping.to_joints(q_cmd))

    def set_motors(self, x_motor: FloatArray) -> None:
        """The motors are at ``x_motor`` (5,); the joints follow through the backlash."""
        x = np.array(x_motor, dtype=float)
        x[1] = self._backlash[0](x_motor[1])
        x[3] = self._backlash[1](x_motor[3])
        x[4] = self._backlash[2](x_motor[4])
        self.x = x
        self.q = self._configuration(x)

    def probe(self) -> ProbeKinematics:
        """True kinematics of the probe now."""
        return self.model.probe(self.q)
