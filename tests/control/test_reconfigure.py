"""The lift-and-reconfigure's plan (control/reconfigure.py): each piece does what it says."""

from __future__ import annotations

from typing import Any

import numpy as np

from octscan.config import load_config
from octscan.control.reconfigure import (
    EdgeHold,
    ik_starts,
    line_steps,
    plan_reconfiguration,
    shrink_rect,
    solve_point_ik,
)
from octscan.scan.scenario import build_scenario

RECT = (40.0, 40.0, 480.0, 440.0)


def _scenario():
    return build_scenario(load_config(None, ["control.visibility_rect_px=[40,40,480,440]"]))


def test_the_ik_puts_the_lens_on_the_point_perpendicular_and_inside():
    sc = _scenario()
    lim, m = sc.controller.limits, sc.plane.m
    point = sc.path_axis_mm[115]  # behind the right edge for the branch the scan arrives on
    q = solve_point_ik(sc.model, point, m, RECT, lim.q_min, lim.q_max,
                       ik_starts(sc.q_initial, sc.q_initial, lim.q_max))  # fmt: skip
    assert q is not None
    probe = sc.model.probe(q)
    assert np.linalg.norm(probe.t_c0_oct - point) < 1e-2
    assert abs(probe.n @ m) < 1e-2
    u, v = probe.s_ck_px
    assert RECT[0] <= u <= RECT[2] and RECT[1] <= v <= RECT[3]
    assert np.all(q >= lim.q_min) and np.all(q <= lim.q_max)


def _plan_from_90_to_115(**margins: float) -> tuple[Any, Any, Any]:
    """The circle's scenario, its IK at point 90 and a plan from there to point 115."""
    sc = _scenario()
    lim, m = sc.controller.limits, sc.plane.m
    starts = ik_starts(sc.q_initial, sc.q_initial, lim.q_max)
    q0 = solve_point_ik(sc.model, sc.path_axis_mm[90], m, RECT, lim.q_min, lim.q_max, starts)
    assert q0 is not None
    found = plan_reconfiguration(sc.model, q0, sc.q_initial, [sc.path_axis_mm[115]], m, 3.0,
                                 RECT, lim.q_min, lim.q_max, lim.dq_max, **margins)  # fmt: skip
    return sc, q0, found


def test_a_planned_reconfiguration_keeps_every_step_within_bounds_and_the_lens_inside():
    # Start on one branch at point 90, plan to point 115 (on the other).
    sc, q0, found = _plan_from_90_to_115()
    lim, m = sc.controller.limits, sc.plane.m
    assert found is not None
    index, plan = found
    assert index == 0
    qs = np.array([q0, *plan.q_steps])
    assert np.all(np.abs(np.diff(qs, axis=0)) <= lim.dq_max + 1e-9)
    assert np.all(qs >= lim.q_min - 1e-12) and np.all(qs <= lim.q_max + 1e-12)
    heights = []
    for q in plan.q_steps:
        probe = sc.model.probe(q)
        u, v = probe.s_ck_px
        assert RECT[0] <= u <= RECT[2] and RECT[1] <= v <= RECT[3]
        heights.append(float(m @ (probe.t_c0_oct - sc.path_axis_mm[115])))
    assert np.array_equal(plan.q_steps[-1], plan.q_target)
    assert max(heights) >= 3.0 - 1e-3  # lifted off on the way
    assert np.linalg.norm(sc.model.probe(plan.q_target).t_c0_oct - sc.path_axis_mm[115]) < 1e-2


def test_line_steps_reach_the_target_within_the_step_bound():
    dq_max = np.array([0.1, 0.1, 2.0, 2.0, 2.0])
    steps = line_steps(np.zeros(5), np.array([1.0, -0.35, 3.0, 0.0, 0.0]), dq_max)
    assert len(steps) == 10 and np.array_equal(steps[-1], [1.0, -0.35, 3.0, 0.0, 0.0])
    assert np.all(np.abs(np.diff([np.zeros(5), *steps], axis=0)) <= dq_max + 1e-12)


def test_the_edge_hold_counts_visibility_steps_at_one_desired_point():
    hold = EdgeHold(3)
    at_edge = ("visibility_u_max", "q_y_max")
    assert not hold.update((5, 1), at_edge) and not hold.update((5, 1), ("beta_max",))
    assert not hold.update((5, 1), at_edge)
    assert hold.update((5, 1), at_edge)
    assert not hold.update((5, 2), at_edge)  # the desired point advanced: the count starts again


def test_a_margin_keeps_the_move_and_the_target_that_far_inside():
    sc, q0, found = _plan_from_90_to_115(margin_px=6.0, target_margin_px=4.0)
    m = sc.plane.m
    assert found is not None
    _, plan = found
    u, v = sc.model.probe(plan.q_target).s_ck_px
    inner = shrink_rect(RECT, 6.0 + 4.0 - 1e-6)
    assert inner[0] <= u <= inner[2] and inner[1] <= v <= inner[3]
    # Every step inside the rectangle; the lifted move (between the lift and the descent,
    # >= lift / 4 above the tissue) inside the one shrunk by the margin.
    inside_margin = shrink_rect(RECT, 6.0 - 1e-6)
    for q in plan.q_steps:
        probe = sc.model.probe(q)
        u, v = probe.s_ck_px
        assert RECT[0] <= u <= RECT[2] and RECT[1] <= v <= RECT[3]
        if float(m @ (probe.t_c0_oct - sc.path_axis_mm[115])) >= 0.75:
            assert inside_margin[0] <= u <= inside_margin[2]
            assert inside_margin[1] <= v <= inside_margin[3]


def test_shrink_rect_moves_each_side_inwards():
    assert shrink_rect((40.0, 40.0, 480.0, 440.0), 2.0) == (42.0, 42.0, 478.0, 438.0)
