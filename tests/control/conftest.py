"""Shared material for the controller tests.

- ``exact_qp``: quadprog (Goldfarb-Idnani), an exact dense solver independent of osqp and daqp,
  as the reference optimum of a :class:`~octscan.control.qp.QpProblem`;
- ``closed_loop_qps``: the controller's own QPs, recorded from closed-loop scans together with
  the observation each was built from (for the task-space quantities J, J_d, J_r, m);
- a terminal-summary hook through which tests report counts (``report``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import quadprog

import octscan.scan.stepper as stepper
from octscan.config import load_config
from octscan.control.controller import Controller, ControlStep, Observation
from octscan.control.qp import QpProblem
from octscan.scan.scenario import Scenario, build_scenario
from octscan.sim.runner import run_scan

_REPORT: list[str] = []


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001 - pytest hook
    if _REPORT:
        terminalreporter.section("octscan control: solver outcomes")
        for line in _REPORT:
            terminalreporter.write_line(line)


@pytest.fixture(scope="session")
def report() -> Callable[[str], None]:
    """Print a line now (visible with -s) and in the terminal summary."""

    def _report(line: str) -> None:
        print(line)
        _REPORT.append(line)

    return _report


# --------------------------------------------------------------------------------------------
# The exact reference.


def solve_with_quadprog(problem: QpProblem) -> tuple[np.ndarray, float]:
    """(x, f) of min 1/2 x'Mx + c'x s.t. l <= Ax <= u, with quadprog.

    quadprog minimizes 1/2 x'Gx - a'x subject to C'x >= b: each finite u_i gives the row
    -A_i x >= -u_i and each finite l_i the row A_i x >= l_i; infinite bounds are skipped.
    """
    cols: list[np.ndarray] = []
    rhs: list[float] = []
    for a_i, lo, up in zip(problem.A, problem.l, problem.u, strict=True):
        if np.isfinite(up):
            cols.append(-a_i)
            rhs.append(-up)
        if np.isfinite(lo):
            cols.append(a_i)
            rhs.append(lo)
    C = np.array(cols, dtype=float).T if cols else np.zeros((problem.M.shape[0], 0))
    x, f, *_ = quadprog.solve_qp(
        np.array(problem.M, dtype=float), -np.array(problem.c, dtype=float), C, np.array(rhs), 0
    )
    return np.asarray(x, dtype=float), float(f)


@pytest.fixture(scope="session")
def exact_qp() -> Callable[[QpProblem], tuple[np.ndarray, float]]:
    return solve_with_quadprog


# --------------------------------------------------------------------------------------------
# The controller's own QPs, from closed-loop runs.

POLYLINE = [
    "path.kind=image_polyline",
    "path.image_points=[[200,150],[420,180],[450,330],[250,350]]",
    "scene.normal=[0.3,-0.2,-0.93]",
]

RUNS: tuple[tuple[str, ...], ...] = (
    *(
        (f"sim.normal_noise_cone_deg={psi}", f"sim.seed={seed}")
        for psi in (0, 33, 62, 84)
        for seed in (0, 1, 2)
    ),
    ("control.use_thresholds=false", "sim.normal_noise_cone_deg=0"),
    ("control.use_thresholds=false", "sim.normal_noise_cone_deg=62", "sim.seed=5"),
    (*POLYLINE, "sim.normal_noise_cone_deg=0"),
    (*POLYLINE, "sim.normal_noise_cone_deg=33", "sim.seed=4"),
    # The default rectangle never binds in these runs; a small one and a long horizon N do.
    ("control.visibility_rect_px=[250,200,390,280]", "sim.normal_noise_cone_deg=33", "sim.seed=1"),
    ("control.horizon_steps=40", "sim.normal_noise_cone_deg=62", "sim.seed=2"),
)
"""Closed-loop runs whose QPs are collected: psi in {0, 33, 62, 84} deg over several seeds,
Fig. 6 (b)'s mode without thresholds, an image polyline on a differently tilted tissue, and two
runs where the visibility constraint (20) binds."""

MAX_STEPS = 300
"""Steps per run (enough for initial positioning, contact and a good part of the path)."""


@dataclass(frozen=True)
class RecordedStep:
    """One step of a closed-loop run: what the controller saw, and the QP it built."""

    obs: Observation
    problem: QpProblem
    eta_mm: float
    dq_applied: np.ndarray
    """The solver's answer to ``problem`` (before the lens-step and push scalings of
    Controller.step, which act after the solve and are tested on their own)."""


@dataclass(frozen=True)
class RecordedRun:
    overrides: tuple[str, ...]
    scenario: Scenario
    steps: list[RecordedStep]


def record_run(overrides: tuple[str, ...], max_steps: int = MAX_STEPS) -> RecordedRun:
    """Run a scan with a controller that also records its observations.

    The runner's own ``keep_problems`` list is used for the QPs; the observations come from a
    :class:`Controller` subclass swapped into the stepper for the duration of the run.
    """
    steps_obs: list[tuple[Observation, ControlStep]] = []

    class RecordingController(Controller):
        def step(self, obs: Observation) -> ControlStep:
            out = super().step(obs)
            steps_obs.append((obs, out))
            return out

    # The paper's setup: one step, one B-scan, per desired point (tests/conftest.py).
    config = load_config(
        None, ["path.bscan_spacing_mm=1.0", *overrides, f"control.max_steps={max_steps}"]
    )
    scenario = build_scenario(config)
    original = stepper.Controller
    stepper.Controller = RecordingController  # type: ignore[misc]
    try:
        result = run_scan(scenario, keep_problems=True)
    finally:
        stepper.Controller = original  # type: ignore[misc]
    assert len(result.problems) == len(steps_obs)
    steps = []
    for problem, (obs, out) in zip(result.problems, steps_obs, strict=True):
        assert problem is out.problem
        steps.append(RecordedStep(obs, problem, out.eta_mm, np.array(out.solution.dq)))  # type: ignore[arg-type]
    return RecordedRun(overrides, scenario, steps)


@pytest.fixture(scope="session")
def closed_loop_runs() -> list[RecordedRun]:
    return [record_run(overrides) for overrides in RUNS]


@pytest.fixture(scope="session")
def record_scan() -> Callable[..., RecordedRun]:
    """:func:`record_run`, for tests that need a run of their own."""
    return record_run
