"""The twin reuses a frame and a truth only while their inputs are unchanged (CPU at rest)."""

from __future__ import annotations

import numpy as np

from octscan.bridge import messages as msg
from octscan.config import load_config
from octscan.twin.endoscope_render import EndoscopeScene, render_endoscope
from octscan.twin.sensors import encode_image
from octscan.twin.simulator import TwinSimulator


def _rendered_now(twin: TwinSimulator) -> bytes:
    """The frame of the current true state, rendered from scratch."""
    t = twin.truth()
    scene = EndoscopeScene(
        camera=twin.true_camera,
        camera_position_c0_mm=t.camera_position_c0_mm,
        model=twin.true_model,
        q_ins=t.q_true[:3],
        plane=twin.scenario.plane,
    )
    image = render_endoscope(scene, twin.render_settings, np.random.default_rng(0)).image_bgr
    return encode_image(image, twin.config.twin.frame_encoding, twin.config.twin.jpeg_quality)


def _move(twin: TwinSimulator, dx: np.ndarray) -> None:
    """Command the joints by dx and run the joint loop for 20 ms."""
    cmd = msg.JointCommand(position=twin.servo.x + dx)
    cmd.header.seq = twin.last_command_seq + 1
    assert twin.command(cmd)
    for _ in range(10):
        twin.tick(0.002)


def test_at_rest_the_frame_is_reused_and_a_motion_renders_again() -> None:
    twin = TwinSimulator(load_config(None))
    first = twin.endoscope_frame(twin.truth())
    assert first.data == _rendered_now(twin)
    for _ in range(10):
        twin.tick(0.002)  # holding: nothing moves
    again = twin.endoscope_frame(twin.truth())
    assert again.data is first.data  # the same bytes object: not rendered again
    _move(twin, np.array([0.0, 0.0, 1.0, 0.3, -0.2]))
    moved = twin.endoscope_frame(twin.truth())
    assert moved.data != first.data
    assert moved.data == _rendered_now(twin)


def test_a_render_that_draws_random_numbers_is_never_reused() -> None:
    twin = TwinSimulator(load_config(None, ["twin.render.noise_sigma_dn=1.5"]))
    a = twin.endoscope_frame(twin.truth())
    b = twin.endoscope_frame(twin.truth())
    assert a.data != b.data  # fresh sensor noise in every frame, as before


def test_the_truth_follows_the_robot_and_is_the_callers_to_keep() -> None:
    twin = TwinSimulator(load_config(None))
    t0 = twin.truth()
    t0.q_true[0] += 1.0  # the caller's copy
    assert twin.truth().q_true[0] == twin.robot.q[0]
    _move(twin, np.array([0.0, 0.0, 2.0, 0.0, 0.0]))
    assert not np.array_equal(twin.truth().probe.t_c0_oct, t0.probe.t_c0_oct)
