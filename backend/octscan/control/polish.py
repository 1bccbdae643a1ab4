"""Active-set polishing: turn an approximate QP solution into the exact one it points at.

osqp's ADMM iterates identify which constraints bind long before they are accurate to the
precision this badly-conditioned QP needs (image terms ~1e5 px^2/mm^2 against the 1e-6
regularization). Given a guess of the active set W, the optimum solves the equality-constrained
KKT system

    [ M    A_W^T ] [ x   ]   [ -c  ]
    [ A_W  0     ] [ y_W ] = [ b_W ]

with b_W the active bound of each row in W. Its solution is exact up to round-off. A guess can be
off by a weakly active row (a visibility bound whose multiplier is ~1e-6, because the cheap
camera/regularization directions can satisfy it), so the guess is corrected a few times, as a
primal active-set method does: the most violated row joins W, rows whose dual has the wrong sign
leave it. The full KKT check (:mod:`octscan.control.kkt`) has the last word.

The QP has 5 variables and 7 rows: products run on Python floats and the linear solve calls
LAPACK's dgesv directly, because at this size numpy's per-call overhead dominates the flops.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from octscan.control.kkt import KktResiduals
from octscan.control.qp import QpProblem
from octscan.types import FloatArray

MAX_ROUNDS = 6


def _dot(row: list[float], x: list[float]) -> float:
    return sum([a * b for a, b in zip(row, x, strict=True)])


def guess_active_set(
    problem: QpProblem, x: FloatArray, y: FloatArray, slack_tol: float
) -> tuple[list[bool], list[bool]]:
    """Rows judged active at their upper and at their lower bound (7 flags each).

    A row is active at a bound if its dual has that bound's sign and is not negligible, or if
    the iterate sits within ``slack_tol`` (relative) of the bound without a dual pointing away.
    """
    xs = x.tolist()
    ys = y.tolist()
    y_floor = 1e-9 * max(1.0, max(map(abs, ys)))
    up: list[bool] = []
    lo: list[bool] = []
    for row, yi, low, high in zip(
        problem.A.tolist(), ys, problem.l.tolist(), problem.u.tolist(), strict=True
    ):
        a = _dot(row, xs)
        is_up = yi > y_floor or (high - a <= slack_tol * (1.0 + abs(high)) and yi >= 0.0)
        is_lo = not is_up and (
            yi < -y_floor or (a - low <= slack_tol * (1.0 + abs(low)) and yi <= 0.0)
        )
        up.append(is_up)
        lo.append(is_lo)
    return up, lo


def solve_on_active_set(
    problem: QpProblem, upper_active: list[bool], lower_active: list[bool]
) -> tuple[FloatArray, FloatArray] | None:
    """Exact (x, y) for the given active set; None if the KKT matrix is singular."""
    rows = [i for i, (a, b) in enumerate(zip(upper_active, lower_active, strict=True)) if a or b]
    n = problem.M.shape[0]
    k = len(rows)
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = problem.M
    rhs = np.empty(n + k)
    rhs[:n] = -problem.c
    if k:
        a_w = problem.A[rows]
        kkt[:n, n:] = a_w.T
        kkt[n:, :n] = a_w
        rhs[n:] = [problem.u[i] if upper_active[i] else problem.l[i] for i in rows]
    _lu, _piv, sol, info = lapack.dgesv(kkt, rhs)
    if info != 0:
        return None
    y = np.zeros(problem.l.size)
    y[rows] = sol[n:]
    return sol[:n], y


def polish(
    problem: QpProblem, x0: FloatArray, y0: FloatArray, slack_tol: float, primal_tol: float
) -> tuple[FloatArray, FloatArray, KktResiduals] | None:
    """The exact optimum near (x0, y0) and its KKT residuals, or None if not found.

    The final pass over the rows is the KKT check of :mod:`octscan.control.kkt`, done in place:
    the primal violation and the dual signs are what the loop tests, complementarity is exact
    by construction (inactive rows carry y = 0, active rows sit on their bound), and the
    stationarity residual M x + c + A^T y measures the round-off of the linear solve.
    """
    up, lo = guess_active_set(problem, x0, y0, slack_tol)
    rows_a = problem.A.tolist()
    lower = problem.l.tolist()
    upper = problem.u.tolist()
    for _ in range(MAX_ROUNDS):
        sol = solve_on_active_set(problem, up, lo)
        if sol is None:
            return None
        x, y = sol
        xs = x.tolist()
        ys = y.tolist()
        worst, worst_violation, worst_is_up, wrong = -1, primal_tol, False, False
        primal = 0.0
        for i, row in enumerate(rows_a):
            a = _dot(row, xs)
            primal = max(primal, a - upper[i], lower[i] - a)
            if a - upper[i] > worst_violation:
                worst, worst_violation, worst_is_up = i, a - upper[i], True
            elif lower[i] - a > worst_violation:
                worst, worst_violation, worst_is_up = i, lower[i] - a, False
            if (up[i] and ys[i] < 0.0) or (lo[i] and ys[i] > 0.0):
                up[i] = lo[i] = False
                wrong = True
        if worst < 0 and not wrong:
            mx = problem.M @ x
            aty = problem.A.T @ y
            residual = float(np.abs(mx + problem.c + aty).max())
            scale = max(
                1.0, float(np.abs(mx).max()), float(np.abs(problem.c).max()), float(np.abs(aty).max())
            )
            if not np.isfinite(residual):
                return None
            return x, y, KktResiduals(primal, residual / scale, 0.0)
        if worst >= 0:
            up[worst] = worst_is_up
            lo[worst] = not worst_is_up
    return None
