"""A scan that stops progressing ends stalled, with what held it back (``control.stall_timeout_s``).

Algorithm 1 never skips a point: at one out of reach the controller stays at the joint limit for
as long as the step budget lasts (3000 steps, a minute at 50 Hz). The stall watch ends such a
scan once k has not advanced for ``control.stall_timeout_s`` of simulated time after the initial
positioning, in the path check's words; paths it can scan it leaves alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.scan.metrics import scan_metrics
from octscan.scan.path_check import check_path
from octscan.scan.scan_path import build_path, scan_scenario
from octscan.scan.scenario import Scenario, build_scenario
from octscan.scan.stall import StallWatch
from octscan.scan.stepper import ScanStepper
from octscan.sim.runner import make_sensing, run_scan

OUT_OF_REACH_PX = [[320.0, 240.0], [100.0, 240.0]]
"""From the image centre to the left: its far half needs the camera beyond q_x = -30 mm."""


def stuck_scan(*overrides: str) -> Scenario:
    base = build_scenario(load_config(None, list(overrides)))
    return scan_scenario(base, build_path(base, OUT_OF_REACH_PX, base.q_initial, None))


def steps_at_last_point(k: np.ndarray) -> int:
    """Steps since k last advanced (or since the start)."""
    changes = np.flatnonzero(np.diff(k))
    return len(k) - (int(changes[-1]) + 1 if len(changes) else 0)


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def test_the_watch_counts_from_the_end_of_the_positioning_and_each_advance_of_k() -> None:
    clock = FakeClock()
    watch = StallWatch(2.0, clock)
    for t in (0.0, 5.0, 10.0):  # the initial positioning: however long, no stall
        clock.now_s = t
        assert not watch.step(0, (), positioning=True)
    clock.now_s = 11.9
    assert not watch.step(0, ("q_x_min",), positioning=False)
    clock.now_s = 12.0  # 2 s since the positioning's last step
    assert watch.step(0, ("q_x_min",), positioning=False)
    assert watch.limiting() == ("q_x_min",)
    clock.now_s = 12.5
    assert not watch.step(1, (), positioning=False)  # k advanced: the clock restarts
    clock.now_s = 14.0
    watch.restart()  # the robot held (paused) until now
    clock.now_s = 15.9
    assert not watch.step(1, (), positioning=False)
    clock.now_s = 16.0
    assert watch.step(1, (), positioning=False)
    assert watch.stalled_for_s() == pytest.approx(2.0)


def test_a_starved_loop_is_late_not_stalled() -> None:
    """Live, the timeout is of the clock and of steps at the control period: a loop that ran 3
    steps in 3 s (the host's cores taken) has not had the chance to progress."""
    clock = FakeClock()
    watch = StallWatch(3.0, clock, min_steps=150)
    assert not watch.step(4, (), positioning=False)
    for i in range(1, 150):
        clock.now_s = 1.0 * i  # 1 s per step
        assert not watch.step(4, ("orientation",), positioning=False)
    clock.now_s += 1.0
    assert watch.step(4, ("orientation",), positioning=False)  # the 150th step at k = 4
    assert watch.stalled_steps() == 150
    watch.restart()
    clock.now_s += 0.02
    assert not watch.step(4, (), positioning=False) and watch.stalled_steps() == 1


def test_a_path_out_of_reach_ends_stalled_after_the_timeout_with_the_checks_reason() -> None:
    scenario = stuck_scan()
    result = run_scan(scenario)
    metrics = scan_metrics(result)
    assert not result.done and result.stalled
    k = np.asarray(result.timeline["k"])
    period_s = scenario.config.twin.control_period_s
    timeout_steps = round(scenario.config.control.stall_timeout_s / period_s)
    # It stopped at the first step past the timeout at the point it could not reach (150 steps),
    # not after the step budget (3000).
    assert steps_at_last_point(k) == pytest.approx(timeout_steps, abs=1)
    assert metrics["steps"] < scenario.config.control.max_steps
    stuck_k = int(k[-1])
    assert metrics["stopped_by"] == (
        f"stalled: no progress for 3.0 s at k = {stuck_k} ({len(scenario.path_axis_mm)} "
        "points): joint limit: q_x min"
    )
    # The path check predicted that point unreachable, in the same words.
    check = check_path(scenario)
    verdict = check.per_point[stuck_k]
    assert not verdict.reachable and verdict.reason == "joint limit: q_x min"
    assert all(p.reachable for p in check.per_point[:stuck_k])


def test_the_timeout_is_simulated_time_and_configurable() -> None:
    result = run_scan(stuck_scan("control.stall_timeout_s=1.0"))
    k = np.asarray(result.timeline["k"])
    assert result.stalled and steps_at_last_point(k) == pytest.approx(50, abs=1)
    assert result.stopped_by.startswith("stalled: no progress for 1.0 s")


def test_the_step_budget_spent_is_not_done() -> None:
    scenario = build_scenario(load_config(None, ["control.max_steps=60"]))
    result = run_scan(scenario)
    assert not result.done and result.stalled
    assert len(result.timeline["k"]) == 60
    assert result.stopped_by.startswith("step budget (control.max_steps = 60) spent at k = ")


@pytest.mark.parametrize("overrides", [(), ("sim.normal_noise_cone_deg=84", "sim.seed=6")])
def test_a_reachable_path_never_stalls(overrides: tuple[str, ...]) -> None:
    """The paper's circle, also with psi = 84 deg (its slowest points take 12 steps here)."""
    result = run_scan(build_scenario(load_config(None, list(overrides))))
    assert result.done and not result.stalled and result.stopped_by == ""


def test_a_hold_restarts_the_clock_of_a_stepper() -> None:
    """On the live robot a pause is no lack of progress: the controller restarts the watch."""
    scenario = stuck_scan("control.stall_timeout_s=1.0")
    sensing = make_sensing(scenario)
    clock = FakeClock()
    try:
        stepper = ScanStepper(scenario, sensing, clock=clock)
        while not stepper.finished and stepper.stall.stalled_for_s() < 0.9:
            clock.now_s += 0.02
            stepper.step()
        assert not stepper.finished
        clock.now_s += 30.0  # paused for 30 s
        stepper.stall.restart()
        clock.now_s += 0.02
        stepper.step()
        assert not stepper.finished and stepper.stall.stalled_for_s() < 0.1
        while stepper.step() is not None:
            clock.now_s += 0.02
        assert stepper.result.stalled
    finally:
        sensing.close()
