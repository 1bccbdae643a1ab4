"""The mapping module of Fig. 3: configuration q -> joint space x, sent to the robot bridge.

q = [alpha_rad, beta_rad, d_mm, q_x_mm, q_y_mm] (configuration space, what the QP computes);
x = [rotation_rad, bending_tendon_mm, insertion_mm, q_c1_mm, q_c2_mm] (joint space, what the
motors are position-controlled on):

- rotation and insertion are driven directly;
- the bending section is driven by an antagonistic tendon pair at ``bending_tendon_offset_mm``
  from its neutral axis: a constant-curvature bend of beta needs a tendon pull r * beta;
- the endoscope's two tendon pairs q_m = [q_c1, q_c2] move the camera by J_c q_m (eq. 1). The
  camera's depth change is neglected (Section III-A), so q_m solves the x-y rows of J_c:
  q_m = J_c[:2]^-1 [q_x, q_y], and the third row of J_c (the depth) is not used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan.errors import ConfigError
from octscan.types import FloatArray

JOINT_NAMES = ("rotation_rad", "bending_tendon_mm", "insertion_mm", "q_c1_mm", "q_c2_mm")


@dataclass(frozen=True)
class JointMapping:
    """Parameters of q <-> x."""

    bending_tendon_offset_mm: float
    J_c: FloatArray
    """(3, 2) [mm/mm]; its top 2 x 2 block must be invertible."""

    def __post_init__(self) -> None:
        try:
            jc = np.asarray(self.J_c, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError("robot.J_c", "must be a finite 3 x 2 matrix") from exc
        if jc.shape != (3, 2) or not np.all(np.isfinite(jc)):
            raise ConfigError("robot.J_c", "must be a finite 3 x 2 matrix")
        if np.linalg.cond(jc[:2, :]) > 1e9:
            raise ConfigError(
                "robot.J_c", "its x-y block is singular: tendons cannot move the camera"
            )
        if not 0 < self.bending_tendon_offset_mm < np.inf:
            raise ConfigError("robot.bending_tendon_offset_mm", "must be > 0")

    def to_joints(self, q: FloatArray) -> FloatArray:
        """X from q, shape (5,) -> (5,)."""
        q = np.asarray(q, dtype=float)
        q_m = np.linalg.solve(np.asarray(self.J_c)[:2, :], q[3:5])
        return np.array([q[0], self.bending_tendon_offset_mm * q[1], q[2], q_m[0], q_m[1]])

    def to_configuration(self, x: FloatArray) -> FloatArray:
        """Q from x (the inverse of :meth:`to_joints`), shape (5,) -> (5,)."""
        x = np.asarray(x, dtype=float)
        t = np.asarray(self.J_c) @ x[3:5]
        return np.array([x[0], x[1] / self.bending_tendon_offset_mm, x[2], t[0], t[1]])
