"""The twin's low-level joint controller: what a robot's motor drives do with position targets.

Each joint moves towards its target at no more than its speed limit; targets outside the joint
limits are clamped. ``hold`` makes the current position the target (watchdog, lost backend,
E-stop). The state is the motor side x; backlash and tendon slack come after (TrueRobot).
"""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


class JointServo:
    """Rate-limited position control of the five joints x."""

    def __init__(
        self,
        x_initial: FloatArray,
        x_min: FloatArray,
        x_max: FloatArray,
        speed_max: FloatArray,
    ) -> None:
        self.x_min = np.asarray(x_min, dtype=float)
        self.x_max = np.asarray(x_max, dtype=float)
        self.speed_max = np.asarray(speed_max, dtype=float)
        if np.any(self.x_min > self.x_max):
            raise ValueError("joint limits: x_min must be <= x_max")
        self.x = np.clip(np.asarray(x_initial, dtype=float), self.x_min, self.x_max)
        self.velocity = np.zeros(5)
        self.target = self.x.copy()
        self._speed_cap = self.speed_max.copy()

    def set_target(self, x_target: FloatArray, speed_cap: FloatArray | None = None) -> bool:
        """Track ``x_target`` (clamped to the limits); returns True if it had to be clamped."""
        target = np.asarray(x_target, dtype=float)
        clamped = np.clip(target, self.x_min, self.x_max)
        self.target = clamped
        cap = self.speed_max.copy()
        if speed_cap is not None:
            # 0 means "the bridge's own limit"; a client may only slow a joint down.
            requested = np.asarray(speed_cap, dtype=float)
            use = requested > 0
            cap[use] = np.minimum(cap[use], requested[use])
        self._speed_cap = cap
        return bool(np.any(clamped != target))

    def hold(self) -> None:
        """Stop where the joints are."""
        self.target = self.x.copy()
        self.velocity = np.zeros(5)

    def tick(self, dt_s: float) -> bool:
        """Advance the drives by ``dt_s``; returns whether the joints moved."""
        if np.array_equal(self.target, self.x):
            # At rest (holding, most of the time): the same x and a zero velocity as the general
            # step below gives, without its temporaries, 500 times a second.
            if self.velocity.any():
                self.velocity = np.zeros(5)
            return False
        step = np.clip(self.target - self.x, -self._speed_cap * dt_s, self._speed_cap * dt_s)
        self.x = self.x + step
        self.velocity = step / dt_s
        return True
