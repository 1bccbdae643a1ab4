"""A scan that stops progressing: no advance of k for ``control.stall_timeout_s``.

Algorithm 1 never skips a point (lines 14-15): at a point it cannot reach, the robot stays at
whatever holds it back, a joint limit, the visibility rectangle, an orientation it cannot reach,
for as long as the step budget lasts. :class:`StallWatch` sees that from k alone: the clock
starts when the initial positioning ends and restarts at each advance of k (and at each hold
of the live robot: a pause, a stale camera); once it passes the timeout the scan is stalled.
It also keeps the active QP rows of the last steps at the current point, which say what held
it back (:func:`octscan.control.holding_back.holding_back`).

Whose clock: ``sim run`` counts simulated time (steps x the control period), so that a run gives
the same answer on any machine; the live controller its own monotonic clock, and the steps it
ran as well (``min_steps``): a loop the host starved of the cores (a fresh clone's suite beside a
busy loop saw 3 s pass at one point at a fraction of the loop's rate) has not had the timeout's
worth of steps to make progress with, and is not stalled yet.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from octscan.control.holding_back import REASON_WINDOW_STEPS, limiting_rows


def stall_steps(timeout_s: float, period_s: float) -> int:
    """The steps at the control period ``period_s`` in ``timeout_s`` (0 for no timeout)."""
    return round(timeout_s / period_s) if math.isfinite(timeout_s) else 0


class StallWatch:
    """No progress on k for ``timeout_s`` on ``clock`` [s] and over at least ``min_steps`` steps."""

    def __init__(self, timeout_s: float, clock: Callable[[], float], min_steps: int = 0) -> None:
        self.timeout_s = timeout_s
        self.clock = clock
        self.min_steps = min_steps
        self._k: int | None = None
        self._since_s: float | None = None
        self._steps = 0
        self._window: list[tuple[str, ...]] = []

    def restart(self) -> None:
        """The robot held (paused, a stale sensor): no lack of progress until now."""
        if self._since_s is not None:
            self._since_s, self._steps = self.clock(), 0

    def step(self, k: int, rows: tuple[str, ...], positioning: bool) -> bool:
        """After a step: ``k`` the desired point now, ``rows`` the step's active QP rows.

        ``positioning``: the step was one of the initial positioning (the clock waits for its
        end). Returns whether the scan is stalled.
        """
        now = self.clock()
        if positioning or k != self._k or self._since_s is None:
            self._k, self._since_s, self._steps, self._window = k, now, 0, []
            return False
        self._steps += 1
        self._window.append(rows)
        del self._window[:-REASON_WINDOW_STEPS]
        return now - self._since_s >= self.timeout_s and self._steps >= self.min_steps

    def stalled_steps(self) -> int:
        """Steps since k last advanced (or the clock restarted)."""
        return self._steps

    def stalled_for_s(self) -> float:
        """How long k has not advanced [s] (0 before the clock started)."""
        return 0.0 if self._since_s is None else self.clock() - self._since_s

    def limiting(self) -> tuple[str, ...]:
        """The QP rows active in at least half of the last steps at the current point."""
        return limiting_rows(self._window)
