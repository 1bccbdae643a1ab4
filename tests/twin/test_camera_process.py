"""The real-time twin's camera renders in a process of its own, the frames it would render itself.

Rendered elsewhere (off the interpreter that times the OCT), a frame must be the same image, the
same markers' visibility, frame after frame, as the twin's in-process render of the same true
state: the worker's simulator comes from the same configuration and seeds.
"""

from __future__ import annotations

import numpy as np

from octscan.config import load_config
from octscan.twin.camera_process import CameraProcess
from octscan.twin.simulator import TwinSimulator


def test_frames_rendered_in_the_camera_process_are_the_twins_own():
    # Sensor noise on (per-frame random draws): the two renders must draw alike, in order.
    config = load_config(
        None,
        [
            "twin.render.noise_sigma_dn=2.0",
            "twin.render.hide_marker=1",
            "twin.render.hide_from_frame=1",
            "twin.render.hide_frames=1",
        ],
    )
    here = TwinSimulator(config)
    camera = CameraProcess(config)
    camera.start()
    try:
        q = here.robot.q.copy()
        for seq, dq in enumerate(([0.0] * 5, [0.02, -0.01, 0.5, 0.1, 0.0], [0.0] * 5)):
            here.robot.set_motors(here.scenario.mapping.to_joints(q + np.array(dq)))
            snapshot = here.truth()
            here.frame_seq = seq - 1  # as the bridge numbers them; frame 1 hides marker 1
            mine = here.endoscope_frame(snapshot)
            theirs, visible = camera.frame(snapshot, seq - 1)
            assert theirs.data == mine.data, f"frame {seq} differs"
            assert (theirs.width_px, theirs.height_px) == (mine.width_px, mine.height_px)
            np.testing.assert_array_equal(visible, here.last_visible)
    finally:
        camera.close()
