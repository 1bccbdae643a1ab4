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
"""

from __future__ import annotations

import numpy as np

from octscan.control.qp import QpProblem
from octscan.types import FloatArray

MAX_ROUNDS = 6


def guess_active_set(
    problem: QpProblem, x: FloatArray, y: FloatArray, slack_tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rows judged active at their upper and at their lower bound, as boolean masks (7,).

    A row is active at a bound if its dual has that bound's sign and is not negligible, or if
    the iterate sits within ``slack_tol`` (relative) of the bound without a dual pointing away.
    """
    ax = (problem.A @ x).tolist()
    ys = y.tolist()
    y_floor = 1e-9 * max(1.0, max(map(abs, ys)))
    up = []
    lo = []
    for a, yi, low, high in zip(ax, ys, problem.l.tolist(), problem.u.tolist(), strict=True):
        is_up = yi > y_floor or (high - a <= slack_tol * (1.0 + abs(high)) and yi >= 0.0)
        is_lo = not is_up and (
            yi < -y_floor or (a - low <= slack_tol * (1.0 + abs(low)) and yi <= 0.0)
        )
        up.append(is_up)
        lo.append(is_lo)
    return np.array(up), np.array(lo)


def solve_on_active_set(
    problem: QpProblem, upper_active: np.ndarray, lower_active: np.ndarray
) -> tuple[FloatArray, FloatArray] | None:
    """Exact (x, y) for the given active set; None if the KKT matrix is singular."""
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
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        return None
    y = np.zeros(problem.l.size)
    y[rows] = sol[n:]
    return sol[:n], y


def polish(
    problem: QpProblem, x0: FloatArray, y0: FloatArray, slack_tol: float, primal_tol: float
) -> tuple[FloatArray, FloatArray] | None:
    """The exact optimum near (x0, y0), or None if a few active-set corrections do not find it.

    The returned pair satisfies primal feasibility (within ``primal_tol``) and the dual signs;
    stationarity holds by construction up to the round-off that the caller's KKT check measures.
    """
    up, lo = guess_active_set(problem, x0, y0, slack_tol)
    for _ in range(MAX_ROUNDS):
        sol = solve_on_active_set(problem, up, lo)
        if sol is None:
            return None
        x, y = sol
        ax = problem.A @ x
        violation = np.maximum(ax - problem.u, problem.l - ax)
        wrong = (up & (y < 0)) | (lo & (y > 0))
        worst = int(np.argmax(violation))
        violated = violation[worst] > primal_tol
        if not violated and not wrong.any():
            return x, y
        up &= ~wrong
        lo &= ~wrong
        if violated:
            if ax[worst] > problem.u[worst]:
                up[worst] = True
            else:
                lo[worst] = True
    return None
