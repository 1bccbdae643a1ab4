"""The board on its own thread: normal and path pose at the camera rate, off the control path.

The ChArUco detection costs a few milliseconds (``bench/bench_perception.py``), more than the
rest of a step's perception together, and it need not hold the control loop: m and the path
change only with the camera. :class:`BoardWorker` takes the newest frame (a frame still waiting
when a newer one comes is dropped and counted), detects the board while the loop goes on, and
hands back the latest result with the camera translation of its frame, which the estimator
carries to the present (:meth:`~octscan.perception.estimator.ImageEstimator.board_now`).
OpenCV releases the GIL while it works, so on two cores the detection runs beside the loop.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from octscan.perception.board import BoardDetector, BoardObservation
from octscan.types import FloatArray


@dataclass(frozen=True)
class BoardResult:
    """One frame's board, as the worker found it."""

    observation: BoardObservation
    camera_mm: FloatArray
    """The camera's translation when the frame was exposed (3,) [mm]."""
    duration_s: float
    """Wall time of the detection."""
    index: int
    """Counts the results, from 1."""


class BoardWorker:
    """A thread that detects the board in the newest submitted frame."""

    def __init__(self, detector: BoardDetector) -> None:
        self._detector = detector
        self._cond = threading.Condition()
        self._pending: tuple[np.ndarray, FloatArray] | None = None
        self._latest: BoardResult | None = None
        self._busy = False
        self._closed = False
        self.dropped = 0
        """Frames replaced by a newer one before the worker got to them."""
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="octscan-board", daemon=True)
        self._thread.start()

    def submit(self, image: np.ndarray, camera_mm: FloatArray) -> None:
        with self._cond:
            if self._closed:
                return
            if self._pending is not None:
                self.dropped += 1
            self._pending = (image, np.asarray(camera_mm, dtype=float).copy())
            self._cond.notify_all()

    def latest(self) -> BoardResult | None:
        with self._cond:
            return self._latest

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until every submitted frame is done (tests, benchmarks); False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def _run(self) -> None:
        index = 0
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._closed or self._pending is None:
                    return
                image, camera = self._pending
                self._pending = None
                self._busy = True
            t0 = time.perf_counter()
            try:
                obs = self._detector.detect(image)
            except BaseException as exc:  # keep the reason; the estimator keeps the last pose
                with self._cond:
                    self.error = exc
                    self._busy = False
                    self._cond.notify_all()
                continue
            index += 1
            result = BoardResult(obs, camera, time.perf_counter() - t0, index)
            with self._cond:
                self._latest = result
                self._busy = False
                self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)
