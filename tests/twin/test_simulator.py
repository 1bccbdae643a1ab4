"""The twin's true robot: its model errors act as configured, its tissue as chosen (issue 3)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.bridge import messages as msg
from octscan.config import load_config
from octscan.twin.simulator import TwinSimulator
from octscan.world.true_robot import rotated_scaled_jc


def _twin(*overrides: str) -> TwinSimulator:
    return TwinSimulator(load_config(None, list(overrides)))


def _drive(twin: TwinSimulator, x: np.ndarray, seconds: float = 1.0) -> None:
    """Command x and run the joint loop until it is reached (commands repeated: no watchdog)."""
    dt = 1.0 / twin.config.twin.joint_rate_hz
    seq = twin.last_command_seq + 1
    for i in range(round(seconds / 0.02)):
        cmd = msg.JointCommand(position=np.asarray(x, dtype=float))
        cmd.header.seq = seq + i
        assert twin.command(cmd)
        for _ in range(round(0.02 / dt)):
            twin.tick(dt)


def _q_to_x(twin: TwinSimulator, q: np.ndarray) -> np.ndarray:
    return twin.scenario.mapping.to_joints(q)


Q_SIDE = np.array([-2.0, 1.2, 50.0, 2.0, -1.0])


def test_without_errors_the_truth_is_the_model() -> None:
    twin = _twin("sim.tissue=penetrable")
    _drive(twin, _q_to_x(twin, Q_SIDE))
    truth = twin.truth()
    model = twin.scenario.model.probe(Q_SIDE)
    np.testing.assert_allclose(truth.q_true, Q_SIDE, atol=1e-9)
    np.testing.assert_allclose(truth.probe.t_c0_oct, model.t_c0_oct, atol=1e-9)
    np.testing.assert_allclose(truth.R_c0_oct[:, 2], model.n, atol=1e-12)
    np.testing.assert_allclose(truth.marker_uv_px[:2], model.s_ck_px, atol=1e-9)


def test_instrument_length_errors_move_the_true_lens_along_the_probe() -> None:
    twin = _twin("sim.tissue=penetrable", "sim.probe_length_error_mm=1.5")
    _drive(twin, _q_to_x(twin, Q_SIDE))
    model = twin.scenario.model.probe(Q_SIDE)
    offset = twin.truth().probe.t_c0_oct - model.t_c0_oct
    np.testing.assert_allclose(offset, 1.5 * model.n, atol=1e-9)


def test_bending_length_error_changes_the_tip_but_not_its_direction() -> None:
    twin = _twin("sim.tissue=penetrable", "sim.bending_length_error_mm=2.0")
    _drive(twin, _q_to_x(twin, Q_SIDE))
    model = twin.scenario.model.probe(Q_SIDE)
    truth = twin.truth()
    assert np.linalg.norm(truth.probe.t_c0_oct - model.t_c0_oct) > 0.5
    np.testing.assert_allclose(truth.R_c0_oct[:, 2], model.n, atol=1e-12)


def test_jc_error_moves_the_camera_by_the_true_jc() -> None:
    twin = _twin("sim.jc_scale_error=1.2", "sim.jc_rotation_error_deg=10")
    x = _q_to_x(twin, Q_SIDE)
    _drive(twin, x)
    true_jc = rotated_scaled_jc(twin.scenario.mapping.J_c, 1.2, 10.0)
    np.testing.assert_allclose(twin.truth().camera_position_c0_mm[:2], (true_jc @ x[3:5])[:2])
    assert np.linalg.norm(twin.truth().camera_position_c0_mm[:2] - Q_SIDE[3:5]) > 0.3


def test_intrinsics_error_shows_in_where_the_markers_really_appear() -> None:
    twin = _twin("sim.tissue=penetrable", "sim.focal_error_ratio=1.05",
                 "sim.principal_point_error_px=[4, -3]")  # fmt: skip
    _drive(twin, _q_to_x(twin, Q_SIDE))
    t = twin.truth()
    nominal = twin.scenario.camera.project(t.probe.t_ck_oct)
    true = twin.true_camera.project(t.probe.t_ck_oct)
    np.testing.assert_allclose(t.marker_uv_px[:2], true, atol=1e-9)
    assert np.linalg.norm(true - nominal) > 4.0
    # The frame still carries the calibrated intrinsics, as a real camera's driver would.
    frame = twin.endoscope_frame(t)
    assert (frame.fx_px, frame.cx_px) == (320.0, 319.5)


def test_backlash_swallows_a_small_reversal_of_the_bending_tendon() -> None:
    width = 0.2
    twin = _twin("sim.tissue=penetrable", f"sim.backlash_bending_tendon_mm={width}")
    x = _q_to_x(twin, Q_SIDE)
    _drive(twin, x)
    beta_before = twin.truth().q_true[1]
    back = x.copy()
    back[1] -= 0.8 * width  # less than the dead band: the bend does not follow
    _drive(twin, back)
    assert twin.truth().q_true[1] == pytest.approx(beta_before)
    back[1] -= width  # beyond it: it does
    _drive(twin, back)
    r_mm = twin.config.robot.bending_tendon_offset_mm
    assert twin.truth().q_true[1] < beta_before - 0.5 * width / r_mm
    # The joint state reports the motors, which did move: backlash is invisible to the backend.
    assert twin.joint_state().position[1] == pytest.approx(back[1])


def _pressed_in(twin: TwinSimulator, depth_mm: float) -> np.ndarray:
    """A configuration whose model puts the sheath depth_mm into the tissue (search on d)."""
    sc = twin.scenario
    from octscan.world.contact_model import oct_gap_mm

    q = np.array(sc.q_initial, dtype=float)
    for d in np.linspace(40.0, 100.0, 6001):
        q[2] = d
        p = sc.model.probe(q)
        if oct_gap_mm(p.t_c0_oct, p.n, sc.plane, twin.config.robot.sheath_radius_mm) <= -depth_mm:
            return q
    raise AssertionError("no insertion presses the probe in")


def test_compliant_tissue_takes_the_probe_and_reports_the_penetration() -> None:
    twin = _twin("sim.tissue=compliant")
    q = _pressed_in(twin, 0.3)
    _drive(twin, _q_to_x(twin, q))
    t = twin.truth()
    assert t.penetration_mm == pytest.approx(0.3, abs=0.02)
    assert t.gap_mm == pytest.approx(-t.penetration_mm)
    np.testing.assert_allclose(t.probe.t_c0_oct, twin.scenario.model.probe(q).t_c0_oct, atol=1e-9)
    assert twin.truth_message().contact_state == 3
    scan = twin.bscan(t)
    assert scan.a_lines == 512 and len(scan.data) == 512 * scan.depth_samples


def test_rigid_tissue_deflects_the_probe_onto_its_surface() -> None:
    twin = _twin("sim.tissue=rigid")
    q = _pressed_in(twin, 0.3)
    _drive(twin, _q_to_x(twin, q))
    t = twin.truth()
    assert t.penetration_mm == 0.0 and t.gap_mm == pytest.approx(0.0, abs=1e-9)


COUNTERS = (
    "commands_accepted", "rejected_malformed", "rejected_version", "rejected_nonfinite",
    "rejected_estop", "rejected_stale", "clamped_to_limits",
)  # fmt: skip


def _command_cases() -> list[dict]:
    import json

    from octscan.bridge import generate

    return json.loads((generate.VECTORS_DIR / "commands.json").read_text())["cases"]


@pytest.mark.parametrize("case", _command_cases(), ids=lambda c: c["name"])
def test_the_twin_does_what_the_command_vectors_say(case: dict) -> None:
    """shared/vectors/commands.json: the behaviour every bridge must have, on the twin."""
    import dataclasses

    twin = _twin()
    for step in case["steps"]:
        before = dataclasses.asdict(twin.counters)
        payload = bytes.fromhex(step["cdr_hex"])
        if step["key"].endswith("cmd/joints"):
            twin.receive_command(step["key_version"], payload)
        else:
            twin.receive_estop(step["key_version"], payload)
        after = dataclasses.asdict(twin.counters)
        changed = {k for k in COUNTERS if after[k] != before[k]}
        expect = step["expect"]
        if expect == "estop":
            assert twin.estop_engaged, step
        elif expect == "reset":
            assert not twin.estop_engaged, step
        elif expect == "clamped_to_limits":
            assert changed == {"clamped_to_limits", "commands_accepted"}, step
        else:
            assert changed == {expect}, (step, changed)
