"""The path check: a dry run of the controller on the model with the configured model errors
says which stretches are reachable."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.limits.visibility import REASON_OUTSIDE
from octscan.controller.telemetry import CONSTRAINT_NAMES
from octscan.errors import ConfigError
from octscan.scan.path_check import (
    REASON_VISIBILITY,
    PathCheck,
    check_path,
)
from octscan.scan.scan_path import build_path, preset_points, scan_scenario
from octscan.scan.scenario import Scenario, build_scenario
from octscan.world.model_errors import NO_MODEL_ERRORS, TWIN_MODEL_ERRORS

POLYLINE_PX = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]
OPEN_RECTANGLE_PX = [[180.0, 200.0], [460.0, 200.0], [460.0, 320.0], [180.0, 320.0]]
"""Its two ends, on the left side, need the camera beyond q_x = -30 mm."""
CENTRE_BOX_PX = (250.0, 200.0, 350.0, 300.0)
"""A visibility rectangle that holds the probe away from the polyline's second half."""
WIDE_CAMERA = [
    "robot.q_min=[-4.71, -2.1, 0.0, -60.0, -60.0]",
    "robot.q_max=[6.28, 2.1, 100.0, 60.0, 60.0]",
]


def scan_of(
    pixels: Sequence[Sequence[float]],
    rect: tuple[float, float, float, float] | None = None,
    overrides: Sequence[str] = (),
) -> Scenario:
    """The scan of a path drawn at the default start, as the service builds it."""
    base = build_scenario(load_config(None, list(overrides)))
    return scan_scenario(base, build_path(base, pixels, base.q_initial, rect))


def circle_scan() -> Scenario:
    base = build_scenario(load_config(None))
    return scan_of(preset_points(base, "circle", base.q_initial))


@pytest.fixture(scope="module")
def circle() -> PathCheck:
    return check_path(circle_scan())


@pytest.fixture(scope="module")
def polyline() -> PathCheck:
    return check_path(scan_of(POLYLINE_PX))


@pytest.fixture(scope="module")
def rectangle() -> PathCheck:
    return check_path(scan_of(OPEN_RECTANGLE_PX))


@pytest.fixture(scope="module")
def boxed() -> PathCheck:
    return check_path(scan_of(POLYLINE_PX, CENTRE_BOX_PX))


def unreachable(check: PathCheck) -> list[str]:
    return [s.reason for s in check.stretches if not s.reachable]


@pytest.mark.parametrize("name", ["circle", "polyline"])
def test_the_default_paths_are_fully_reachable(name: str, request: pytest.FixtureRequest) -> None:
    check: PathCheck = request.getfixturevalue(name)
    assert check.reachable_fraction == 1.0
    assert len(check.stretches) == 1
    assert check.stretches[0].reachable and check.stretches[0].reason == ""
    assert all(p.reachable and p.failed == () for p in check.per_point)


def test_the_rectangle_ends_are_held_back_by_the_camera_range(rectangle: PathCheck) -> None:
    """The camera stops at q_x = -30 mm and the orientation error stays above e_o,t there."""
    last = len(rectangle.per_point) - 1
    assert unreachable(rectangle) == ["joint limit: q_x min", "joint limit: q_x min"]
    bad = [p for p in rectangle.per_point if not p.reachable]
    assert [p.k for p in bad] == [0, last]
    for p in bad:
        assert p.q_end[3] == pytest.approx(-30.0)
        assert "q_x_min" in p.limiting
        assert p.failed == ("orientation",)
        assert p.orientation_err > 0.1
        assert p.steps_spent >= 40
    # The check skipped past the first point and found the rest of the path reachable.
    assert all(p.reachable for p in rectangle.per_point[1:last])


def test_the_camera_range_is_what_holds_the_rectangle_back() -> None:
    """With the camera free to go to +-60 mm the same path is reachable all along."""
    wide = check_path(scan_of(OPEN_RECTANGLE_PX, overrides=WIDE_CAMERA))
    assert wide.reachable_fraction == 1.0
    assert min(p.q_end[3] for p in wide.per_point) < -30.0


def test_a_tight_visibility_rectangle_cuts_off_part_of_the_path(
    boxed: PathCheck, polyline: PathCheck
) -> None:
    assert 0.0 < boxed.reachable_fraction < 1.0
    # The polyline starts left of the rectangle: those points are skipped, with the edge their
    # desired position lies beyond (the first without a step spent on it; the last, inside when
    # its turn came, left the rectangle as the camera moved)...
    first_bad = boxed.stretches[0]
    assert not first_bad.reachable and first_bad.first == 0 and first_bad.last > 0
    assert first_bad.reason == f"{REASON_OUTSIDE} (left edge)"
    assert boxed.per_point[0].steps_spent == 0
    # ...and where the desired points are inside but the probe is held at an edge, the check
    # names the rectangle's row among the constraints that hold it back.
    held = [r for r in unreachable(boxed) if REASON_VISIBILITY in r]
    assert held, unreachable(boxed)
    # The same path with the default rectangle is reachable all along.
    assert polyline.reachable_fraction == 1.0


# Not the boxed path: held at the box's edges the check makes the scan's lift-and-reconfigure
# searches (four that find nothing, each up to control.visibility_search_max_iterations SLSQP
# iterations, seconds on a loaded machine), which the scan makes too, the robot held meanwhile.
@pytest.mark.parametrize("name", ["circle", "rectangle"])
def test_the_check_runs_faster_than_the_scan_would(
    name: str, request: pytest.FixtureRequest
) -> None:
    check: PathCheck = request.getfixturevalue(name)
    assert check.real_time_s == pytest.approx(check.steps * 0.02)
    assert check.wall_time_s < check.real_time_s


@pytest.mark.parametrize("name", ["circle", "polyline", "rectangle", "boxed"])
def test_one_verdict_per_point_and_stretches_cover_each_point_once(
    name: str, request: pytest.FixtureRequest
) -> None:
    check: PathCheck = request.getfixturevalue(name)
    n_points = len(check.per_point)
    assert [p.k for p in check.per_point] == list(range(n_points))
    covered = [k for s in check.stretches for k in range(s.first, s.last + 1)]
    assert covered == list(range(n_points))
    for s in check.stretches:
        points = check.per_point[s.first : s.last + 1]
        assert all(p.reachable == s.reachable and p.reason == s.reason for p in points)
        assert (s.reason == "") == s.reachable
    for a, b in zip(check.stretches, check.stretches[1:], strict=False):
        assert (a.reachable, a.reason) != (b.reachable, b.reason)
    reachable = sum(p.reachable for p in check.per_point)
    assert check.reachable_fraction == pytest.approx(reachable / n_points)
    assert check.steps == sum(p.steps_spent for p in check.per_point)
    json.dumps(check.to_json())


def test_noise_never_enters_the_check_and_without_errors_it_is_the_ideal_models() -> None:
    """Measurement noise does not enter the prediction; with no model errors (``errors=
    NO_MODEL_ERRORS``, or perception.mode model's none) the check is the ideal model's."""
    # The same controller in both modes (eta_3, the contact hysteresis's dwell and its
    # penetration regulation are by mode),
    # and the same tissue: the images mode's dry run takes a rigid one as penetrable (its probe
    # is the kinematic pose the images show, scan/path_check.py's dry_run_tissue).
    same = ["control.eta.contact_mm=-0.1", "control.contact_hysteresis.dwell_steps=30",
            "control.contact_hysteresis.regulate_penetration=false",
            "sim.tissue=penetrable"]  # fmt: skip
    # Images mode's QP keeps the lens IMAGES_QP_MARGIN_PX inside the configured rectangle
    # (scan/edge_reconfigure.py's qp_params): the model-mode run gets that rectangle itself.
    inner = "control.visibility_rect_px=[45,45,595,435]"
    ideal = check_path(scan_of(POLYLINE_PX, overrides=[*same, inner]))
    noisy = check_path(
        scan_of(
            POLYLINE_PX,
            overrides=[
                *same,
                "perception.mode=images",
                "sim.image_noise_px=3.0",
                "sim.normal_noise_cone_deg=10.0",
            ],
        ),
        errors=NO_MODEL_ERRORS,
    )
    assert noisy.steps == ideal.steps
    assert noisy.stretches == ideal.stretches
    q_noisy = np.array([p.q_end for p in noisy.per_point])
    np.testing.assert_allclose(q_noisy, [p.q_end for p in ideal.per_point], atol=1e-9)


def test_the_configured_model_errors_are_the_checks_margin() -> None:
    """The dry run's true robot carries the configured errors: with a true J_c 1.3 times the
    model's the commanded camera travels less for the same path, and the images mode's default
    errors (the twin's) enter without being named."""
    ideal = check_path(scan_of(OPEN_RECTANGLE_PX))
    erred = check_path(scan_of(OPEN_RECTANGLE_PX, overrides=["sim.jc_scale_error=1.3"]))
    camera_travel = [max(abs(p.q_end[3]) for p in c.per_point) for c in (ideal, erred)]
    assert camera_travel[1] < camera_travel[0] / 1.1
    # The two ends the model's camera range held back are within the true camera's reach.
    assert erred.reachable_fraction == 1.0 > ideal.reachable_fraction
    twin = scan_of(OPEN_RECTANGLE_PX, overrides=["perception.mode=images"])
    np.testing.assert_allclose(
        [p.q_end for p in check_path(twin).per_point],
        [p.q_end for p in check_path(twin, errors=TWIN_MODEL_ERRORS).per_point],
        atol=1e-9,
    )


def test_a_spent_step_budget_leaves_the_rest_unchecked() -> None:
    check = check_path(scan_of(POLYLINE_PX), max_total_steps=50)
    assert check.steps == 50
    assert check.steps == sum(p.steps_spent for p in check.per_point)
    last = check.stretches[-1]
    assert not last.reachable and last.reason.startswith("not checked")
    assert last.last == len(check.per_point) - 1
    assert check.per_point[0].reachable


def test_the_row_names_are_the_runtimes() -> None:
    from octscan.scan.path_check import QP_ROW_NAMES

    assert QP_ROW_NAMES == CONSTRAINT_NAMES


def test_a_step_budget_below_one_is_refused() -> None:
    with pytest.raises(ConfigError, match="max_steps_per_point"):
        check_path(scan_of(POLYLINE_PX), max_steps_per_point=0)
