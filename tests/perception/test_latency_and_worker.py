"""Where the robot was when a frame was exposed, and the board on its own thread."""

from __future__ import annotations

import threading

import numpy as np

from octscan.perception.board import BoardObservation
from octscan.perception.board_worker import BoardWorker
from octscan.perception.joint_history import JointHistory


def test_joint_history_interpolates_between_stamps_and_clamps_outside():
    h = JointHistory(horizon_ns=1000)
    assert h.at(5) is None and h.latest() is None
    h.add(100, np.zeros(5))
    h.add(200, np.full(5, 2.0))
    assert np.allclose(h.at(150), 1.0)
    assert np.allclose(h.at(50), 0.0) and np.allclose(h.at(900), 2.0)
    h.add(150, np.full(5, 9.0))  # older than the newest: ignored
    assert np.allclose(h.latest(), 2.0)
    h.add(1500, np.full(5, 3.0))  # the horizon drops what is older than 1000 ns
    assert np.allclose(h.at(100), 3.0)


class _SlowDetector:
    """Stands in for BoardDetector: blocks until released, then reports the image's value."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.seen: list[int] = []

    def detect(self, image: np.ndarray) -> BoardObservation:
        self.entered.set()
        self.release.wait(5.0)
        self.seen.append(int(image[0, 0]))
        return BoardObservation.not_found(f"frame {int(image[0, 0])}")


def test_the_worker_takes_the_newest_frame_and_drops_the_waiting_ones():
    det = _SlowDetector()
    worker = BoardWorker(det)  # type: ignore[arg-type]
    try:
        worker.submit(np.full((2, 2), 1, np.uint8), np.zeros(3))
        assert det.entered.wait(5.0)
        for value in (2, 3, 4):  # while frame 1 is being detected
            worker.submit(np.full((2, 2), value, np.uint8), np.full(3, value))
        det.release.set()
        assert worker.wait_idle(5.0)
        # Frame 1 was being detected; of 2, 3, 4 only the newest was left waiting.
        assert det.seen == [1, 4]
        assert worker.dropped == 2
        result = worker.latest()
        assert result is not None and result.observation.reason == "frame 4"
        assert np.allclose(result.camera_mm, 4.0) and result.index == len(det.seen)
    finally:
        worker.close()
    worker.submit(np.zeros((2, 2), np.uint8), np.zeros(3))  # after close: ignored, no error
