"""Algorithm 1's scan progress: which desired point a step aims at, and the mode of each step.

- The first ``initial_steps`` steps hold the first desired point (initial positioning, Fig. 4).
- With thresholds (Section VI-C) the desired point advances (k <- k + 1, lines 14-15) only after
  a step that ends with e_o < e_o,t, e_i < e_i,t and contact detected. The step after such a step
  is a tracking step; after any other step the controller positions on the same point.
- Without thresholds (Fig. 6 (b)) the desired point advances at every step after the initial
  positioning; all those steps are tracking steps.
- The scan is done once the last point has been reached (thresholds held at it) with
  thresholds, or once a step has aimed at it without.
- A point the probe cannot reach within its constraints (its desired image position outside
  the visibility rectangle, eq. 20) is skipped with the reason (:meth:`ScanProgress.skip`); the
  step after a skip positions on the next point. Skipping the last point ends the scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Mode(StrEnum):
    """What a step is doing."""

    POSITIONING = "positioning"
    TRACKING = "tracking"
    DONE = "done"


@dataclass(frozen=True)
class Thresholds:
    """e_o,t (dimensionless |n^T m|) and e_i,t [px] of Section VI-C."""

    orientation: float = 0.1
    image_px: float = 10.0
    enabled: bool = True


class ScanProgress:
    """Tracks k over a path of ``n_points`` desired points."""

    def __init__(self, n_points: int, thresholds: Thresholds, initial_steps: int) -> None:
        if n_points < 1:
            raise ValueError("a scan path needs at least one point")
        self.n_points = n_points
        self.thresholds = thresholds
        self.initial_steps = initial_steps
        self.k = 0
        self.step_index = 0
        self._held_last = False
        self.reached = [False] * n_points
        self.skipped: dict[int, str] = {}
        """The points skipped, by index, with why."""
        self.done = False

    @property
    def mode(self) -> Mode:
        """The mode of the step about to run."""
        if self.done:
            return Mode.DONE
        if self.step_index < self.initial_steps:
            return Mode.POSITIONING
        if not self.thresholds.enabled:
            return Mode.TRACKING
        return Mode.TRACKING if self._held_last else Mode.POSITIONING

    def holds(self, orientation_err: float, image_err_px: float, contact: bool) -> bool:
        """Algorithm 1, line 14."""
        t = self.thresholds
        return bool(orientation_err < t.orientation and image_err_px < t.image_px and contact)

    def finish_step(self, orientation_err: float, image_err_px: float, contact: bool) -> bool:
        """Record the end of a step aimed at point ``k``; returns whether the thresholds held.

        The errors are the controller's own estimates after the step's motion.
        """
        held = self.holds(orientation_err, image_err_px, contact)
        if held:
            self.reached[self.k] = True
        index = self.step_index
        self.step_index += 1
        if index < self.initial_steps - 1:
            self._held_last = False
            return held
        # From the last step of the initial positioning on, Algorithm 1 applies.
        if self.thresholds.enabled:
            self._held_last = held
            if held:
                self._advance()
        else:
            self._advance()
        return held

    def skip(self, reason: str) -> None:
        """Skip point ``k`` with ``reason`` without a step aimed at it counting as reached.

        The next step positions on the next point (a jump across the skipped stretch is no
        tracking step); after the last point the scan is done.
        """
        if self.done:
            return
        self.skipped[self.k] = reason
        self._held_last = False
        if self.k + 1 >= self.n_points:
            self.done = True
            return
        self.k += 1

    def _advance(self) -> None:
        if self.k + 1 >= self.n_points:
            if self.reached[self.k] or not self.thresholds.enabled:
                self.done = True
            return
        self.k += 1
