"""Polishing: from osqp's approximate iterate to the exact optimum it points at.

osqp's ADMM iterates identify which constraints bind long before they are accurate to the
precision this badly-conditioned QP needs (image terms ~1e5 px^2/mm^2 against the 1e-6
regularization). Polishing fixes that set W and solves the equality-constrained KKT system

    [ M    A_W^T ] [ x   ]   [ -c  ]
    [ A_W  0     ] [ y_W ] = [ b_W ]

exactly. octscan does it with the dense active-set solver (daqp) warm-started on W: when W is
right, daqp confirms it in one iteration and returns the solution of that system; when osqp got
W wrong (typically a weakly active visibility row, whose multiplier is ~1e-6 because the cheap
camera/regularization directions can satisfy it), daqp moves to the right set, and the step is
counted as an exact fallback rather than an osqp success. Either way the KKT check
(:mod:`octscan.control.kkt`) has the last word.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan.control.exact_solver import solve_exact
from octscan.control.kkt import KktResiduals, kkt_residuals
from octscan.control.qp import QpProblem
from octscan.types import FloatArray


def guess_active_set(
    problem: QpProblem, x: FloatArray, y: FloatArray, slack_tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rows judged active at their upper and at their lower bound, boolean masks (7,).

    A row is active at a bound if its dual has that bound's sign and is not negligible, or if
    the iterate sits within ``slack_tol`` (relative) of the bound without a dual pointing away.
    """
    ax = problem.A @ x
    y_floor = 1e-9 * max(1.0, float(np.abs(y).max()))
    up = (y > y_floor) | ((problem.u - ax <= slack_tol * (1.0 + np.abs(problem.u))) & (y >= 0.0))
    lo = (y < -y_floor) | ((ax - problem.l <= slack_tol * (1.0 + np.abs(problem.l))) & (y <= 0.0))
    return up, lo & ~up


@dataclass(frozen=True)
class Polished:
    """An exact optimum, its residuals, and whether osqp's active set was already right."""

    x: FloatArray
    y: FloatArray
    kkt: KktResiduals
    osqp_set_was_optimal: bool


def polish_active_set(problem: QpProblem, up: np.ndarray, lo: np.ndarray) -> Polished | None:
    """The exact optimum, starting from the active set (up, lo); None if daqp fails."""
    exact = solve_exact(problem, up, lo)
    if not exact.ok:
        return None
    return Polished(exact.x, exact.y, kkt_residuals(problem, exact.x, exact.y), exact.iterations <= 1)


def polish(
    problem: QpProblem, x0: FloatArray, y0: FloatArray, slack_tol: float, primal_tol: float
) -> tuple[FloatArray, FloatArray, KktResiduals] | None:
    """The exact optimum near (x0, y0) and its KKT residuals, or None if not found."""
    up, lo = guess_active_set(problem, x0, y0, slack_tol)
    out = polish_active_set(problem, up, lo)
    if out is None or out.kkt.primal > primal_tol:
        return None
    return out.x, out.y, out.kkt
