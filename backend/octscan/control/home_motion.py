"""The way home: lift off the tissue along its normal, then back to the start configuration.

After a scan that stalled at a joint limit or ended in fault, the robot is bent, pushed out,
perhaps pressing on the tissue; every path drawn from there may be out of reach. Home moves it
back to ``robot.q_initial`` (``scenario.q_initial``) in two straight lines in joint space:

1. the lift: the instrument's joints (alpha, beta, d) move the lens ``lift_mm`` along the tissue
   normal m, the least-squares solution on the probe's Jacobian J_ins at the start (as the
   retraction of :mod:`octscan.controller.supervisor` does), clipped to [q_min, q_max];
2. the return: from there to q_initial.

Each step moves every joint by at most its per-step bound ``dq_max`` (eq. 8's bound on Delta q):
the whole increment scaled down together, so that the motion stays on its line.
"""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


def lift_configuration(
    q: FloatArray,
    J_ins: FloatArray,
    m: FloatArray,
    lift_mm: float,
    q_min: FloatArray,
    q_max: FloatArray,
) -> FloatArray:
    """The configuration q with the lens moved ``lift_mm`` along m by the instrument's joints.

    ``J_ins`` (3, 3): d(lens position)/d(alpha, beta, d) at q; ``m``: the tissue normal,
    pointing out of the tissue.
    """
    q = np.asarray(q, dtype=float)
    dq_ins = np.linalg.lstsq(np.asarray(J_ins, dtype=float),
                             np.asarray(m, dtype=float) * lift_mm, rcond=None)[0]  # fmt: skip
    lifted = q.copy()
    lifted[:3] += dq_ins
    return np.clip(lifted, q_min, q_max)


def step_towards(q: FloatArray, target: FloatArray, dq_max: FloatArray) -> FloatArray:
    """One step from q along the line to ``target``, every |Delta q_i| <= dq_max_i."""
    q, target = np.asarray(q, dtype=float), np.asarray(target, dtype=float)
    delta = target - q
    scale = float(np.max(np.abs(delta) / np.asarray(dq_max, dtype=float)))
    return target.copy() if scale <= 1.0 else q + delta / scale


class HomeMotion:
    """The commanded q of each step home: the lift, then the return to ``q_home``."""

    def __init__(
        self,
        q_start: FloatArray,
        q_lift: FloatArray,
        q_home: FloatArray,
        dq_max: FloatArray,
    ) -> None:
        self.waypoints = [np.asarray(q_lift, dtype=float), np.asarray(q_home, dtype=float)]
        self.dq_max = np.asarray(dq_max, dtype=float)
        self.q = np.asarray(q_start, dtype=float).copy()
        self.leg = 0
        """0 while lifting, 1 while returning, 2 once at q_home."""

    @property
    def arrived(self) -> bool:
        return self.leg >= len(self.waypoints)

    def next(self) -> FloatArray | None:
        """The next step's commanded q; None once q_home is reached."""
        while not self.arrived:
            target = self.waypoints[self.leg]
            if np.array_equal(self.q, target):
                self.leg += 1
                continue
            self.q = step_towards(self.q, target, self.dq_max)
            return self.q.copy()
        return None

    def steps_left(self) -> int:
        """How many more steps :meth:`next` gives."""
        q, n = self.q, 0
        for target in self.waypoints[self.leg :]:
            n += int(np.ceil(np.max(np.abs(target - q) / self.dq_max) - 1e-12))
            q = target
        return n
