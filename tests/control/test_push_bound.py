"""The push bound (control/limits/push.py): the lens is never commanded past the tissue surface
by more than control.max_push_mm (when set), even where the initial positioning starts 230 px
from its desired point (where eq. (6)'s soft contact task let the image task push 22 mm in)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.holding_back import REASON_PUSH, holding_back
from octscan.control.limits.push import push_mm, push_row, push_step_scale
from octscan.scan.metrics import scan_metrics
from octscan.scan.result import Q_COLUMNS, ScanResult
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

FAR_FIRST_POINT = (
    "path.kind=image_polyline",
    # bench/bench_path_check_agreement.py --seed 1, path 2: its first point 230 px from the probe.
    "path.image_points=[[464.6,347.7],[519.7,417.6],[602.4,450.4]]",
    "path.bscan_spacing_mm=1.0",
)


def commanded_pushes(result: ScanResult) -> np.ndarray:
    """The push of the lens of each step's commanded q past the true plane [mm]."""
    sc = result.scenario
    qs = np.array([result.timeline[c] for c in Q_COLUMNS], dtype=float).T
    out = []
    for q in qs:
        probe = sc.model.probe(q)
        r = sc.config.robot.sheath_radius_mm
        out.append(push_mm(probe.t_c0_oct, probe.n, sc.plane.m, sc.plane.point_mm, r))
    return np.array(out)


def far_scan(*overrides: str) -> ScanResult:
    return run_scan(build_scenario(load_config(None, [*FAR_FIRST_POINT, *overrides])))


def test_a_far_first_point_never_commands_the_lens_past_the_bound():
    bound = 0.5
    result = far_scan(f"control.max_push_mm={bound}")
    pushes = commanded_pushes(result)
    assert pushes.max() <= bound + 1e-4, f"commanded {pushes.max():.3f} mm past the surface"
    metrics = scan_metrics(result)
    assert result.done and metrics["path_coverage"] >= 0.99
    assert metrics["contact_ratio"] >= 0.9


def test_without_the_bound_the_same_path_pushes_millimetres_in():
    # What the bound prevents (eq. 6 as the paper writes it): the positioning's image task
    # drives the bending, the insertion and the camera through the surface.
    pushes = commanded_pushes(far_scan("control.max_push_mm=null"))
    assert pushes[:9].max() > 10.0


@pytest.mark.parametrize("bound", [0.2, 1.0])
def test_the_bound_is_the_configured_one(bound):
    pushes = commanded_pushes(far_scan(f"control.max_push_mm={bound}"))
    assert pushes.max() <= bound + 1e-4
    assert pushes.max() >= bound - 0.05  # the approach reaches it: the bound is what holds


def test_the_row_keeps_holding_still_feasible_and_never_adds_to_a_push_past_the_bound():
    rng = np.random.default_rng(3)
    J_r = rng.normal(size=(3, 5))
    m = np.array([0.0, 0.0, -1.0])
    lo, up = -np.ones(5), np.ones(5)
    inside = push_row(J_r, m, push_now_mm=0.1, max_push_mm=0.5, dq_lower=lo, dq_upper=up)
    assert inside.upper_mm == pytest.approx(0.4)
    past = push_row(J_r, m, push_now_mm=0.9, max_push_mm=0.5, dq_lower=lo, dq_upper=up)
    assert past.upper_mm == 0.0
    for row in (inside, past):
        assert row.lower_mm < 0.0 <= row.upper_mm
        # The lower bound is out of the box's reach: it never binds.
        assert row.lower_mm < -float(np.abs(row.a) @ np.ones(5))
        np.testing.assert_allclose(row.a, -(m @ J_r))


def test_the_push_is_zero_where_the_sheath_just_touches():
    m = np.array([0.0, 0.0, -1.0])
    n = np.array([1.0, 0.0, 0.0])  # along the surface: the lens r above it touches
    point = np.array([0.0, 0.0, 90.0])
    r = 0.5
    assert push_mm(np.array([3.0, 1.0, 90.0 - r]), n, m, point, r) == pytest.approx(0.0)
    assert push_mm(np.array([3.0, 1.0, 90.0 - r + 0.3]), n, m, point, r) == pytest.approx(0.3)
    assert push_mm(np.array([3.0, 1.0, 80.0]), n, m, point, r) < 0.0


def test_a_curved_step_is_scaled_back_to_the_bound():
    # push(s) = 2 s^2: a step whose end is 2 mm in, with 0.5 allowed, keeps s = 0.5.
    s = push_step_scale(lambda s: 2.0 * s * s, 0.5)
    assert s == pytest.approx(0.5, abs=1e-5) and 2.0 * s * s <= 0.5 + 1e-6
    assert push_step_scale(lambda s: 0.1 * s, 0.5) == 1.0


def test_a_point_held_back_by_the_push_bound_says_so():
    q = np.zeros(5)
    why = holding_back(q, -np.ones(5), np.ones(5), ("push_max",), ("image",), 40)
    assert why == REASON_PUSH
