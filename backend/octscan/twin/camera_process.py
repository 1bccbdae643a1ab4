"""The real-time twin's endoscope camera in a process of its own.

The twin stands in for a robot whose camera and OCT are hardware, each on its own clock. In one
interpreter, the camera's render (7-8 ms of Python and numpy per frame at 30 Hz, holding the
interpreter's lock in pieces) delayed the OCT thread: the B-scans, the controller's clock, left
late by up to tens of ms with a browser on the same two cores. Rendered here, in a worker
process (:mod:`octscan.workers`: ``spawn``, a session of its own at the twin's niceness), the
camera costs the twin's interpreter only a snapshot sent and an encoded frame received.

Measured with the console open beside circle scans (docs/twin.md, "The camera's process"): the
twin's B-scan interval by its own stamps, p99 28-41 ms with the render in the twin's process,
21-24 ms with the camera at 5 Hz (nearly no render), the figure this process aims at.

The worker builds its own :class:`~octscan.twin.simulator.TwinSimulator` from the same
configuration (the same seeds: the same frames, in the same order, as an in-process render) and
renders each frame from the snapshot of the true state it is sent. Lock-step mode renders in
process: there the twin's time waits for the render anyway.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from octscan.bridge import messages as msg
from octscan.config import Config
from octscan.realtime import TWIN_NICE
from octscan.twin.sensors import TruthSnapshot
from octscan.twin.simulator import TwinSimulator
from octscan.types import FloatArray
from octscan.workers import Job, WorkerProcess

FRAME_TIMEOUT_S = 5.0
"""A frame not rendered within this is given up (the camera skips it); the worker is restarted.
A frame takes about 8 ms; a first frame builds the tissue's texture (about a second)."""

_SIM: TwinSimulator | None = None
"""The worker's own simulator (its sensors' part only is used)."""


def start_camera(config: Config) -> None:  # pragma: no cover - in the worker
    """In the worker: build the simulator whose sensors render the frames, and warm it.

    One frame is rendered and dropped (the tissue's texture and the renderer's caches are built
    then, not at the first frame asked for); the random draws start over after it, so that
    frame n is the in-process twin's frame n.
    """
    global _SIM
    sim = TwinSimulator(config, name="octscan twin camera")
    sim.endoscope_frame(sim.truth())
    sim.render_rng = np.random.default_rng(np.random.SeedSequence(config.sim.seed).spawn(2)[0])
    sim.last_visible = np.ones(2)
    sim.frame_seq = -1
    _SIM = sim


def render_frame(
    snapshot: TruthSnapshot, frame_seq: int
) -> tuple[msg.EndoscopeFrame, FloatArray]:  # pragma: no cover - in the worker
    """In the worker: the frame of ``snapshot`` and its markers' visible fractions."""
    if _SIM is None:
        raise RuntimeError("the camera worker was not started (start_camera)")
    _SIM.frame_seq = frame_seq
    frame = _SIM.endoscope_frame(snapshot)
    return frame, _SIM.last_visible.copy()


class CameraProcess:
    """The twin's camera worker: :meth:`frame` renders one frame there."""

    def __init__(self, config: Config) -> None:
        self.worker = WorkerProcess(
            "octscan-twin-camera",
            warm_modules=(__name__,),
            warm_job=Job(__name__, "start_camera", {"config": config}),
            nice=TWIN_NICE,
            max_rss_mb=None,  # a steady renderer: a restart would be a gap in the frames
        )

    def start(self) -> None:
        self.worker.start()

    def frame(self, snapshot: TruthSnapshot, frame_seq: int) -> tuple[msg.EndoscopeFrame, Any]:
        """The frame of ``snapshot`` (WorkerError when it could not be rendered in time)."""
        frame, visible = self.worker.run(
            Job(__name__, "render_frame", {"snapshot": snapshot, "frame_seq": frame_seq}),
            FRAME_TIMEOUT_S,
        )
        return frame, visible

    def close(self) -> None:
        self.worker.close()
