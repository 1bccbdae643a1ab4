"""Where the joints were when an image was taken: a short history of joint states.

A frame is exposed at its ``header.stamp_ns``; by the time the loop reads it the robot has moved
on (a camera at 30 Hz and a loop at 50 Hz: up to a control period later). The motors' positions
at the frame's stamp, interpolated from the joint states around it, let the estimator carry the
frame's measurements to the present through the model (:mod:`octscan.perception.estimator`).
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from octscan.types import FloatArray


class JointHistory:
    """Joint states x (5,) by stamp [ns], kept for ``horizon_ns``; safe across threads."""

    def __init__(self, horizon_ns: int = 500_000_000) -> None:
        self.horizon_ns = horizon_ns
        self._items: deque[tuple[int, FloatArray]] = deque()
        self._lock = threading.Lock()

    def add(self, stamp_ns: int, x: FloatArray) -> None:
        x = np.array(x, dtype=float)
        with self._lock:
            if self._items and stamp_ns < self._items[-1][0]:
                return  # out of order: the newer state already stands
            self._items.append((stamp_ns, x))
            while self._items and self._items[0][0] < stamp_ns - self.horizon_ns:
                self._items.popleft()

    def latest(self) -> FloatArray | None:
        stamped = self.latest_stamped()
        return None if stamped is None else stamped[1]

    def latest_stamped(self) -> tuple[int, FloatArray] | None:
        """The newest state and its stamp [ns] (what a step read: a recording keeps it)."""
        with self._lock:
            if not self._items:
                return None
            stamp, x = self._items[-1]
            return stamp, x.copy()

    def at(self, stamp_ns: int) -> FloatArray | None:
        """X at ``stamp_ns``, linearly interpolated (clamped to the oldest/newest state)."""
        with self._lock:
            items = list(self._items)
        if not items:
            return None
        if stamp_ns <= items[0][0]:
            return items[0][1].copy()
        for (t0, x0), (t1, x1) in zip(items, items[1:], strict=False):
            if t0 <= stamp_ns <= t1:
                a = 0.0 if t1 == t0 else (stamp_ns - t0) / (t1 - t0)
                return np.asarray((1.0 - a) * x0 + a * x1)
        return items[-1][1].copy()
