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

The linear solve calls LAPACK's dgesv directly: at this size (at most 12 x 12) numpy's
per-call checks cost more than the factorization.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from octscan.control.kkt import KktResiduals
from octscan.control.qp import QpProblem
from octscan.types import FloatArray

MAX_ROUNDS = 6
"""Corrections before giving up on osqp's active set and calling the exact solver."""


def guess_active_set(
    problem: QpProblem, x: FloatArray, y: FloatArray, slack_tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rows judged active at their upper and at their lower bound, boolean masks (7,).

    A row is active at a bound if its dual has that bound's sign and is not negligible, or if
    the iterate sits within ``slack_tol`` (relative) of the bound without a dual pointing away.
    (Seven rows: a Python loop costs less here than a dozen numpy calls.)
    """
    ys = y.tolist()
    y_floor = 1e-9 * max(1.0, max(map(abs, ys)))
    up: list[bool] = []
    lo: list[bool] = []
    for a, yi, low, high in zip(
        (problem.A @ x).tolist(), ys, problem.l.tolist(), problem.u.tolist(), strict=True
    ):
        is_up = yi > y_floor or (high - a <= slack_tol * (1.0 + abs(high)) and yi >= 0.0)
        up.append(is_up)
        lo.append(
            not is_up and (yi < -y_floor or (a - low <= slack_tol * (1.0 + abs(low)) and yi <= 0.0))
        )
    return np.array(up), np.array(lo)


def solve_on_active_set(
    problem: QpProblem, upper_active: np.ndarray, lower_active: np.ndarray
) -> tuple[FloatArray, FloatArray, float] | None:
    """Exact (x, y) for the given active set, and the size of its refinement correction.

    The KKT system is solved once (LU with partial pivoting), then refined once with the same
    factors: x <- x - K^-1 (K x - b). The size of that correction, ||dx||_inf in the units of
    Delta q, estimates the error left by the first solve; a large one means the system is too
    ill-conditioned for the answer to be trusted. Returns None if K is singular.
    """
    rows = np.flatnonzero(upper_active | lower_active)
    n = problem.M.shape[0]
    k = rows.size
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = problem.M
    rhs = np.empty(n + k)
    rhs[:n] = -problem.c
    if k:
        a_w = problem.A[rows]
        kkt[:n, n:] = a_w.T
        kkt[n:, :n] = a_w
        rhs[n:] = np.where(upper_active[rows], problem.u[rows], problem.l[rows])
    lu, piv, sol, info = lapack.dgesv(kkt, rhs)
    if info != 0:
        return None
    delta, info = lapack.dgetrs(lu, piv, kkt @ sol - rhs)
    if info != 0:
        return None
    sol = sol - delta
    y = np.zeros(problem.l.size)
    y[rows] = sol[n:]
    return sol[:n], y, float(np.abs(delta[:n]).max())


def polish(
    problem: QpProblem,
    x0: FloatArray,
    y0: FloatArray,
    slack_tol: float,
    primal_tol: float,
) -> tuple[FloatArray, FloatArray, KktResiduals] | None:
    """The exact optimum near (x0, y0) and its KKT residuals, or None if not found.

    The final pass is the KKT check of :mod:`octscan.control.kkt`, done in place: the primal
    violation and the dual signs are what the loop tests, complementarity is exact by
    construction (inactive rows carry y = 0, active rows sit on their bound), the stationarity
    residual M x + c + A^T y measures the round-off of the linear solve, and the refinement
    correction bounds the error of x itself (a relative stationarity residual alone does not:
    along a direction of curvature 1e-6 a tiny residual allows a large error).
    """
    up, lo = guess_active_set(problem, x0, y0, slack_tol)
    lower = problem.l.tolist()
    upper = problem.u.tolist()
    for _ in range(MAX_ROUNDS):
        sol = solve_on_active_set(problem, up, lo)
        if sol is None:
            return None
        x, y, correction = sol
        ys = y.tolist()
        worst, worst_violation, worst_is_up, wrong = -1, primal_tol, False, False
        primal = 0.0
        for i, a in enumerate((problem.A @ x).tolist()):
            over, under = a - upper[i], lower[i] - a
            primal = max(primal, over, under)
            if over > worst_violation:
                worst, worst_violation, worst_is_up = i, over, True
            elif under > worst_violation:
                worst, worst_violation, worst_is_up = i, under, False
            if (up[i] and ys[i] < 0.0) or (lo[i] and ys[i] > 0.0):
                up[i] = lo[i] = False
                wrong = True
        if worst < 0 and not wrong:
            mx = problem.M @ x
            aty = y @ problem.A
            residual = float(np.abs(mx + problem.c + aty).max())
            scale = max(
                1.0,
                float(np.abs(mx).max()),
                float(np.abs(problem.c).max()),
                float(np.abs(aty).max()),
            )
            if not (math.isfinite(residual) and math.isfinite(correction)):
                return None
            return x, y, KktResiduals(primal, residual / scale, 0.0, correction)
        if worst >= 0:
            up[worst] = worst_is_up
            lo[worst] = not worst_is_up
    return None
