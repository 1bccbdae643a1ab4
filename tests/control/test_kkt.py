"""The verified solution satisfies the KKT conditions of eq. (6), case by case.

Each factory builds a QP with the controller's structure (5 unknowns; rows 0-1 visibility on the
instrument columns, rows 2-6 the identity carrying the box) whose optimum lies where its name
says. The checks are computed here, independently of :mod:`octscan.control.kkt`:

- stationarity  M x + c + A'y = 0, relative to the largest of its terms, <= 1e-9;
- dual signs    y_i > 0 only at u_i, y_i < 0 only at l_i (osqp's convention), and y_i = 0 on
  rows with slack;
- primal        l <= A x <= u.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.contact_state import ContactState
from octscan.control.controller import Controller, Observation
from octscan.control.kkt import kkt_residuals
from octscan.control.osqp_solver import OsqpSettings
from octscan.control.qp import N_VISIBILITY_ROWS, QpProblem
from octscan.control.verified_solver import VerifiedQpSolver, VerifiedSolution
from octscan.errors import SolverError
from octscan.scan.scenario import build_scenario

STAT_REL = 1e-9
ACTIVE_TOL = 1e-9


def make_problem(
    M: np.ndarray,
    c: np.ndarray,
    a_vis: np.ndarray,
    l_vis: np.ndarray,
    u_vis: np.ndarray,
    box_l: np.ndarray,
    box_u: np.ndarray,
) -> QpProblem:
    a_vis = np.asarray(a_vis, dtype=float)
    assert a_vis.shape == (2, 5) and np.all(a_vis[:, 3:] == 0.0), "camera columns must be zero"
    return QpProblem(
        M=np.asarray(M, dtype=float),
        c=np.asarray(c, dtype=float),
        A=np.vstack([a_vis, np.eye(5)]),
        l=np.concatenate([l_vis, box_l]).astype(float),
        u=np.concatenate([u_vis, box_u]).astype(float),
    )


BOX = np.array([0.157, 0.157, 2.0, 2.0, 2.0])
A_VIS = np.array([[300.0, -40.0, 12.0, 0.0, 0.0], [25.0, 280.0, -9.0, 0.0, 0.0]])
"""Visibility rows of the size of J_m,ins [px/rad, px/mm]."""
WIDE = np.array([80.0, 80.0])


def _spd(seed: int) -> np.ndarray:
    r = np.random.default_rng(seed).normal(size=(5, 5))
    return r.T @ r + np.eye(5)


# Each factory returns (problem, expected x or None, expected active rows as {row: sign}).
Factory = Callable[[], tuple[QpProblem, np.ndarray | None, dict[int, int]]]


def interior() -> tuple[QpProblem, np.ndarray, dict[int, int]]:
    M = _spd(1)
    x_star = np.array([0.05, -0.03, 0.4, -0.7, 0.2])
    return make_problem(M, -M @ x_star, A_VIS, -WIDE, WIDE, -BOX, BOX), x_star, {}


def on_box_bound() -> tuple[QpProblem, np.ndarray, dict[int, int]]:
    # M diagonal: the unconstrained optimum x_unc = (0.3, ...) is clipped to 0.157 exactly.
    M = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    x_unc = np.array([0.3, 0.01, -0.5, 0.3, -0.1])
    x = x_unc.copy()
    x[0] = BOX[0]
    return make_problem(M, -M @ x_unc, A_VIS, -WIDE, WIDE, -BOX, BOX), x, {2: +1}


def on_visibility_bound() -> tuple[QpProblem, np.ndarray, dict[int, int]]:
    # M = I: x = x_unc projected on the half-space a'x <= u0, multiplier (a'x_unc - u0)/|a|^2.
    a = A_VIS[0]
    x_unc = np.array([0.1, 0.02, 0.5, 0.3, -0.2])
    u0 = 10.0
    assert a @ x_unc > u0
    x = x_unc - a * (a @ x_unc - u0) / (a @ a)
    assert np.all(np.abs(x) < BOX)
    prob = make_problem(np.eye(5), -x_unc, A_VIS, -WIDE, np.array([u0, 80.0]), -BOX, BOX)
    return prob, x, {0: +1}


def on_corner() -> tuple[QpProblem, None, dict[int, int]]:
    # Pulled far out in several directions: the second visibility row at its lower bound, the
    # box at alpha's lower, q_x's upper and q_y's lower bound (four active rows; the active set
    # is confirmed independently by the comparison with quadprog).
    M = _spd(7)
    x_unc = np.array([0.1, -3.0, 0.2, 9.0, -9.0])
    prob = make_problem(M, -M @ x_unc, A_VIS, np.array([-80.0, -20.0]), WIDE, -BOX, BOX)
    return prob, None, {1: -1, 2: -1, 5: +1, 6: -1}


def weakly_active() -> tuple[QpProblem, None, dict[int, int]]:
    # The controller's conditioning: a stiff image-like term (1e5) against the cheap
    # regularization (1e-6). The unconstrained optimum violates the insertion bound row by 1e-3
    # along a direction the objective barely sees, so the row binds with a multiplier ~1e-9
    # while |c| ~ 1e3: a solver that drops it leaves it violated, one that keeps it with a
    # sloppy multiplier fails stationarity.
    g = np.array([1.0, 0.5, 0.0, 0.2, -0.1])
    M = 1e5 * np.outer(g, g) + np.diag([1e-6, 1e-6, 1e-6, 1e-5, 1e-5])
    x_unc = np.array([0.01, 0.01, 0.2 + 1e-3, 0.1, 0.1])
    a_vis = np.array([[0.0, 0.0, 1.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0]])
    l_vis, u_vis = np.array([-1.0, -1.0]), np.array([0.2, 1.0])
    prob = make_problem(M, -M @ x_unc, a_vis, l_vis, u_vis, -BOX, BOX)
    return prob, None, {0: +1}


def degenerate_on_bound() -> tuple[QpProblem, np.ndarray, dict[int, int]]:
    # The unconstrained optimum lies exactly on a box bound: active with a zero multiplier.
    M = _spd(3)
    x_star = np.array([0.05, BOX[1], 0.3, 0.0, 0.0])
    return make_problem(M, -M @ x_star, A_VIS, -WIDE, WIDE, -BOX, BOX), x_star, {}


FACTORIES: dict[str, Factory] = {
    "interior": interior,
    "box_bound": on_box_bound,
    "visibility_bound": on_visibility_bound,
    "corner": on_corner,
    "weakly_active": weakly_active,
    "degenerate_on_bound": degenerate_on_bound,
}


def assert_kkt(problem: QpProblem, sol: VerifiedSolution) -> None:
    x, y = sol.dq, sol.y
    ax = problem.A @ x
    assert np.all(problem.l - 1e-9 <= ax) and np.all(ax <= problem.u + 1e-9), ax
    assert np.all(problem.box_lower <= x) and np.all(x <= problem.box_upper)
    mx, aty = problem.M @ x, problem.A.T @ y
    scale = max(1.0, *np.abs(mx), *np.abs(problem.c), *np.abs(aty))
    stat = np.max(np.abs(mx + problem.c + aty)) / scale
    assert stat <= STAT_REL, f"stationarity {stat:.2e}"
    at_u = problem.u - ax <= ACTIVE_TOL * (1.0 + np.abs(problem.u))
    at_l = ax - problem.l <= ACTIVE_TOL * (1.0 + np.abs(problem.l))
    tiny = 1e-12 * scale
    assert np.all((y <= tiny) | at_u), f"positive dual off its upper bound: y={y}, Ax={ax}"
    assert np.all((y >= -tiny) | at_l), f"negative dual off its lower bound: y={y}, Ax={ax}"


@pytest.mark.parametrize("name", list(FACTORIES))
def test_verified_solution_satisfies_kkt(name, exact_qp):
    problem, x_expected, active = FACTORIES[name]()
    solver = VerifiedQpSolver()
    sol = solver.solve(problem)
    assert sol.source in ("osqp", "exact")
    assert_kkt(problem, sol)
    assert sol.kkt.within(1e-7, 1e-9)
    x_ref, f_ref = exact_qp(problem)
    assert abs(problem.objective(sol.dq) - f_ref) <= 1e-9 * max(1.0, abs(f_ref))
    if x_expected is not None:
        np.testing.assert_allclose(sol.dq, x_expected, rtol=0, atol=1e-9)
    for row, sign in active.items():
        assert np.sign(sol.y[row]) == sign, f"row {row}: y = {sol.y[row]:.3e}, expected sign {sign}"
        bound = problem.u[row] if sign > 0 else problem.l[row]
        assert abs(problem.A[row] @ sol.dq - bound) <= 1e-9 * (1.0 + abs(bound))
    inactive = [i for i in range(problem.l.size) if i not in active]
    if name != "degenerate_on_bound":
        # Rows not expected to bind carry no multiplier.
        assert np.all(np.abs(sol.y[inactive]) <= 1e-12 * max(1.0, np.max(np.abs(problem.c))))


def test_named_multipliers_are_exact():
    # Closed-form multipliers of the two single-active-row factories.
    problem, x, _ = on_box_bound()
    sol = VerifiedQpSolver().solve(problem)
    assert sol.y[2] == pytest.approx(1.0 * (0.3 - BOX[0]), rel=1e-12)
    problem, x, _ = on_visibility_bound()
    sol = VerifiedQpSolver().solve(problem)
    a = A_VIS[0]
    x_unc = -problem.c
    assert sol.y[0] == pytest.approx((a @ x_unc - 10.0) / (a @ a), rel=1e-9)


def test_weakly_active_row_binds_with_its_tiny_multiplier():
    # Closed form with row 0 in the active set: the multiplier is 1e-9 against |c| ~ 2.5e3.
    problem, _, _ = weakly_active()
    K = np.zeros((6, 6))
    K[:5, :5] = problem.M
    K[:5, 5] = K[5, :5] = problem.A[0]
    sol_w = np.linalg.solve(K, np.r_[-problem.c, problem.u[0]])
    assert 0.0 < sol_w[5] < 1e-12 * np.max(np.abs(problem.c))
    sol = VerifiedQpSolver().solve(problem)
    # cond(K) ~ 1.3e11: in double precision the weak directions of x are determined only to
    # cond(K) eps |x| ~ 6e-6 (two correct solvers, or one solver under two numpy/BLAS builds,
    # differ there by ~1e-7). What a solver controls is its backward error: the KKT equations
    # of the active set hold at its answer to the rounding of their own terms.
    rhs = np.r_[-problem.c, problem.u[0]]
    z = np.r_[sol.dq, sol.y[0]]
    scale = np.max(np.abs(K)) * np.max(np.abs(z)) + np.max(np.abs(rhs))
    assert np.max(np.abs(K @ z - rhs)) <= 1e-14 * scale
    forward_bound = np.linalg.cond(K) * np.finfo(float).eps * np.max(np.abs(sol_w))
    np.testing.assert_allclose(sol.dq, sol_w[:5], rtol=0, atol=forward_bound)
    assert sol.y[0] == pytest.approx(sol_w[5], rel=1e-3)


def test_kkt_check_rejects_wrong_points():
    # The residuals detect a non-optimal point, a wrong dual sign and an infeasible point.
    problem, x, _ = on_box_bound()
    sol = VerifiedQpSolver().solve(problem)
    good = kkt_residuals(problem, sol.dq, sol.y)
    assert good.within(1e-7, 1e-9)
    moved = sol.dq.copy()
    moved[1] += 1e-3
    assert not kkt_residuals(problem, moved, sol.y).within(1e-7, 1e-9)
    flipped = sol.y.copy()
    flipped[2] = -flipped[2]
    assert not kkt_residuals(problem, sol.dq, flipped).within(1e-7, 1e-9)
    outside = sol.dq.copy()
    outside[0] = BOX[0] + 1e-3
    assert kkt_residuals(problem, outside, sol.y).primal == pytest.approx(1e-3)


def test_osqp_stopped_after_one_iteration_is_still_solved_exactly(
    closed_loop_runs, exact_qp, report
):
    settings = OsqpSettings(max_iter=1, check_termination=1)
    # (weakly_active has its own tests; it is left out so that a failure here is about max_iter.)
    problems = [f()[0] for name, f in FACTORIES.items() if name != "weakly_active"]
    problems += [rec.problem for run in closed_loop_runs[-3:] for rec in run.steps[:150]]
    solver = VerifiedQpSolver(settings=settings)
    for problem in problems:
        before = (solver.counts.osqp, solver.counts.exact_fallback)
        sol = solver.solve(problem)
        after = (solver.counts.osqp, solver.counts.exact_fallback)
        # The count records how this step was solved.
        expected = {"osqp": (1, 0), "exact": (0, 1)}.get(sol.source)
        assert expected is not None, sol.osqp_status
        assert (after[0] - before[0], after[1] - before[1]) == expected
        assert sol.osqp_iterations == 1
        assert sol.source in ("osqp", "exact"), sol.osqp_status
        assert_kkt(problem, sol)
        _, f_ref = exact_qp(problem)
        assert abs(problem.objective(sol.dq) - f_ref) <= 1e-9 * max(1.0, abs(f_ref))
    c = solver.counts
    report(
        f"osqp max_iter=1 on {len(problems)} QPs: polished osqp iterate {c.osqp}, "
        f"exact fallback {c.exact_fallback}, held {c.held}"
    )
    assert c.held == 0 and c.total == len(problems)


@pytest.fixture(scope="module")
def scenario():
    return build_scenario(load_config(None, []))


def _observation(scenario, **changes) -> Observation:
    model = scenario.model.probe(scenario.q_initial)
    fields = dict(
        model=model,
        n=model.n,
        s_m_px=model.s_ck_px,
        p_d_px=np.array([320.0, 240.0]),
        m=scenario.plane.m,
        contact=ContactState.NO_OBJECT,
    )
    fields.update(changes)
    return Observation(**fields)


def test_finite_observation_is_solved(scenario):
    out = Controller(scenario.controller).step(_observation(scenario))
    assert out.solution.source in ("osqp", "exact")
    assert_kkt(out.problem, out.solution)


@pytest.mark.parametrize(
    "change",
    [
        {"s_m_px": np.array([math.nan, 200.0])},
        {"n": np.array([0.0, math.nan, 1.0])},
        {"m": np.array([math.inf, 0.0, -1.0])},
        {"p_d_px": np.array([math.nan, math.nan])},
    ],
    ids=["s_m nan", "n nan", "m inf", "p_d nan"],
)
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_non_finite_observation_raises_solver_error(scenario, change):
    controller = Controller(scenario.controller)
    with pytest.raises(SolverError) as info:
        controller.step(_observation(scenario, **change))
    bad = info.value.problem
    assert isinstance(bad, QpProblem)
    assert not all(np.all(np.isfinite(v)) for v in (bad.M, bad.c, bad.A, bad.l[:N_VISIBILITY_ROWS]))
    assert controller.solver.counts.total == 0, "a non-finite QP reached the solver"


def test_kkt_residuals_are_infinite_for_nan():
    problem, x, _ = interior()
    y = np.zeros(problem.l.size)
    for bad_x, bad_y in ((np.full(5, np.nan), y), (x, np.full(7, np.nan))):
        res = kkt_residuals(problem, bad_x, bad_y)
        assert math.isinf(res.primal) and math.isinf(res.stationarity_rel)
        assert math.isinf(res.complementarity_rel)
        assert not res.within(1e-7, 1e-9)


def test_iterate_stopped_at_max_iter_is_polished():
    # The module promises that polishing 'also works when osqp stops at its iteration limit'.
    # Regression: osqp >= 1.0 reports max-iter as status 7 (osqp 0.6 used -2); with the old
    # code such iterates were declared unusable and always went to the exact fallback.
    from octscan.control.osqp_solver import OsqpQpSolver

    problem, _, _ = on_visibility_bound()
    raw = OsqpQpSolver(OsqpSettings(max_iter=1, check_termination=1)).solve(problem)
    assert raw.status == "maximum iterations reached"
    assert raw.ok, "a max-iter iterate is declared unusable and goes straight to the fallback"
