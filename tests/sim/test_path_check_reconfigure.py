"""Issue 16 (7): where the visibility rectangle cuts the path, the check plans the scan's way past.

Eq. (20) holds the probe at the rectangle's edge; the scan then lifts off and reconfigures
(control/reconfigure.py) and scans the rest. The check, which plans the same lift-and-reconfigure
with the same bounded search (``control.visibility_search_max_iterations``, a count of SLSQP
iterations), predicts that: its verdict on each point is the scan's outcome there, and it is the
same verdict each time it runs (no wall clock in it).
"""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.reconfigure import (
    SearchBudget,
    ik_starts,
    plan_reconfiguration,
    solve_point_ik,
)
from octscan.errors import ConfigError
from octscan.scan.metrics import scan_metrics
from octscan.scan.path_check import check_path
from octscan.sim.runner import run_scan

RIGHT_EDGE_480 = "control.visibility_rect_px=[40,40,480,440]"
"""The rectangle's right edge cuts the paper's circle (docs/results.md, the cut circles)."""


def reached_points(result) -> list[bool]:
    """Per point: a step at it held Algorithm 1's thresholds (line 14)."""
    tl = result.timeline
    done = {int(k) for k, held, at in zip(tl["k"], tl["thresholds_held"], tl["at_point"],
                                          strict=True) if held and at}  # fmt: skip
    return [k in done for k in range(len(result.scenario.path_axis_mm))]


def test_on_the_circle_cut_by_the_rectangle_the_checks_verdicts_are_the_scans_outcome(
    make_scenario,
) -> None:
    sc = make_scenario(RIGHT_EDGE_480)
    run = run_scan(sc)
    m = scan_metrics(run)
    assert m["done"] and m["reconfigurations"] >= 1  # the scan got past the edge
    check = check_path(sc)
    assert check.reconfigurations >= 1  # so did the check, the same way
    assert [p.reachable for p in check.per_point] == reached_points(run)
    assert check.reachable_fraction >= 0.99


def test_without_the_reconfiguration_the_check_says_held_at_the_edge_as_the_scan_is(
    make_scenario,
) -> None:
    sc = make_scenario(RIGHT_EDGE_480, "control.visibility_reconfigure=false")
    check = check_path(sc)
    assert check.reconfigurations == 0
    run = run_scan(sc)
    assert run.stalled and "visibility" in run.stopped_by
    # The scan stalls held at the edge; the check says so at that point, and agrees before it.
    stuck = max(int(k) for k in run.timeline["k"])
    verdict = check.per_point[stuck]
    assert not verdict.reachable and "visibility: the probe leaves the rectangle" in verdict.reason
    assert [p.reachable for p in check.per_point[:stuck]] == reached_points(run)[:stuck]


def test_the_check_of_a_cut_path_is_the_same_each_time(make_scenario) -> None:
    sc = make_scenario(RIGHT_EDGE_480)
    first, second = check_path(sc), check_path(sc)
    assert first.steps == second.steps
    assert [p.q_end for p in first.per_point] == [p.q_end for p in second.per_point]


def test_a_search_spends_no_more_slsqp_iterations_than_its_budget(make_scenario) -> None:
    """The bound is a count: a search for points out of reach stops once it is spent."""
    sc = make_scenario(RIGHT_EDGE_480)
    limits = sc.controller.limits
    rect = sc.controller.visibility_rect_px
    starts = ik_starts(sc.q_initial, sc.q_initial, limits.q_max)
    # 200 mm beside the tissue's centre: far beyond the camera's and the instrument's reach.
    far = sc.plane.point_mm + np.array([200.0, 200.0, 0.0])
    budget = SearchBudget(150)
    assert solve_point_ik(sc.model, far, sc.plane.m, rect, limits.q_min, limits.q_max, starts,
                          budget=budget) is None  # fmt: skip
    assert budget.exhausted and budget.spent <= 150
    # Unbounded, the same search spends more than that, every start to its end.
    unbounded = SearchBudget()
    solve_point_ik(sc.model, far, sc.plane.m, rect, limits.q_min, limits.q_max, starts,
                   budget=unbounded)  # fmt: skip
    assert unbounded.spent > 150
    # The search over several such points tries none after the budget is spent.
    args = {"model": sc.model, "q_now": sc.q_initial, "q_initial": sc.q_initial,
            "candidates_mm": [far] * 5, "m": sc.plane.m, "lift_mm": 3.0, "rect_px": rect,
            "q_min": limits.q_min, "q_max": limits.q_max, "dq_max": limits.dq_max}  # fmt: skip
    assert plan_reconfiguration(**args, max_iterations=150) is None


def test_the_search_budget_is_a_positive_count() -> None:
    assert load_config(None, []).control.visibility_search_max_iterations == 2000
    for bad in ("0", "-5", "1.5"):
        with pytest.raises(ConfigError, match="visibility_search_max_iterations"):
            load_config(None, [f"control.visibility_search_max_iterations={bad}"])
