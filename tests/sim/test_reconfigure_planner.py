"""The lift-and-reconfigure's search off the loop: the scan holds the robot until its answer.

The live loop may not wait on an SLSQP search (docs/ARCHITECTURE); its planner runs it in a
worker process and the loop polls once per step. Here a planner that answers only after a few
polls stands in for the worker (deterministic), and the worker itself is checked to give the
same answer as the search run in place.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from octscan.scan.edge_reconfigure import MODE_PLANNING
from octscan.scan.metrics import scan_metrics
from octscan.scan.reconfigure_planner import InlinePlanner, WorkerPlanner
from octscan.scan.result import Q_COLUMNS
from octscan.scan.stepper import ScanStepper
from octscan.sim.runner import make_sensing, run_scan

RIGHT_EDGE = "control.visibility_rect_px=[40,40,480,440]"


class SlowPlanner(InlinePlanner):
    """The search's answer only at the ``polls``-th poll after its submission (a worker's)."""

    def __init__(self, polls: int) -> None:
        super().__init__()
        self.polls = polls
        self.submitted: list[dict[str, Any]] = []
        self._left = 0

    def submit(self, kwargs: dict[str, Any]) -> None:
        super().submit(kwargs)
        self.submitted.append(kwargs)
        self._left = self.polls

    def poll(self) -> tuple[bool, Any]:
        self._left -= 1
        return (True, self._answer) if self._left < 0 else (False, None)


def test_a_scan_holds_the_robot_while_the_search_runs_then_completes(make_scenario) -> None:
    sc = make_scenario(RIGHT_EDGE)
    inline = scan_metrics(run_scan(sc))
    planner = SlowPlanner(polls=25)
    stepper = ScanStepper(sc, make_sensing(sc), planner=planner)
    while stepper.step() is not None:
        pass
    result = stepper.result
    m = scan_metrics(result)
    assert m["done"], m["stopped_by"]
    assert m["path_coverage_inside"] >= 0.99 and m["visibility_excursion_px_max"] <= 1.0
    assert m["reconfigurations"] == inline["reconfigurations"] >= 1
    held = result.column("solver") == MODE_PLANNING
    # Each search held the robot until its answer (polled once in the step that submitted it,
    # then once per held step), and not at all otherwise: the commanded q did not move then.
    assert held.sum() == planner.polls * len(planner.submitted)
    q = np.column_stack([result.column(c) for c in Q_COLUMNS])
    moved = np.abs(np.diff(q, axis=0)).max(axis=1)
    assert np.all(moved[held[1:]] == 0.0)
    # The held steps are not spent from the step budget.
    assert stepper.moving_steps == m["steps"] - held.sum()


def test_the_worker_gives_the_search_run_in_place_its_answer(make_scenario) -> None:
    sc = make_scenario(RIGHT_EDGE)
    planner = SlowPlanner(polls=0)
    stepper = ScanStepper(sc, make_sensing(sc), planner=planner)
    while not planner.submitted and stepper.step() is not None:
        pass
    kwargs = planner.submitted[0]
    ready, here = planner.poll()
    assert ready and here is not None
    worker = WorkerPlanner(budget_s=60.0)
    try:
        worker.submit(kwargs)
        for _ in range(6000):
            ready, there = worker.poll()
            if ready:
                break
            time.sleep(0.01)
        assert ready and there is not None
    finally:
        worker.close()
    assert there[0] == here[0]
    np.testing.assert_allclose(there[1].q_target, here[1].q_target, atol=1e-9)
    assert len(there[1].q_steps) == len(here[1].q_steps)
