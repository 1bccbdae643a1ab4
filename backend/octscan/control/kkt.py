"""Optimality check of a QP solution: the Karush-Kuhn-Tucker residuals, scaled.

A solution is trusted only if all three residuals are small relative to the problem's own scale:

- primal: how far A x leaves [l, u] (absolute, in the rows' units: px, rad, mm);
- stationarity: || M x + c + A^T y ||_inf, relative to the largest of its terms;
- complementarity: a dual may be non-zero only on an active bound and with that bound's sign;
  |y_i| times the slack to the bound its sign points at, relative to the same scale times |x|.

The QP has 5 variables and 7 rows, so this runs on Python floats: at that size a loop costs less
than the per-call overhead of a dozen numpy operations, and the check runs every control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan.control.qp import QpProblem
from octscan.types import FloatArray


@dataclass(frozen=True)
class KktResiduals:
    """Residuals; ``*_rel`` divided by the matching scale."""

    primal: float
    stationarity_rel: float
    complementarity_rel: float
    x_correction: float = 0.0
    """Size of the iterative-refinement correction of x, when the solution came from a KKT
    solve (:mod:`octscan.control.polish`); 0 when not measured."""

    def within(self, primal_tol: float, dual_tol: float, x_tol: float = np.inf) -> bool:
        """Whether all residuals are below the tolerances (NaN never is)."""
        return bool(
            self.primal <= primal_tol
            and self.stationarity_rel <= dual_tol
            and self.complementarity_rel <= dual_tol
            and self.x_correction <= x_tol
        )


_NOT_FINITE = KktResiduals(math.inf, math.inf, math.inf)


def kkt_residuals(problem: QpProblem, x: FloatArray, y: FloatArray) -> KktResiduals:
    """Residuals of (x, y) for ``problem``; y signed as in :mod:`octscan.control.qp`."""
    xs = x.tolist()
    ys = y.tolist()
    rows = problem.A.tolist()
    lower = problem.l.tolist()
    upper = problem.u.tolist()
    n = len(xs)
    primal = 0.0
    comp = 0.0
    aty = [0.0] * n
    for row, yi, lo, up in zip(rows, ys, lower, upper, strict=True):
        ax = sum([a * b for a, b in zip(row, xs, strict=True)])
        primal = max(primal, lo - ax, ax - up)
        if yi > 0.0:
            comp = max(comp, yi * (up - ax))
        elif yi < 0.0:
            comp = max(comp, -yi * (ax - lo))
        if yi != 0.0:
            for j in range(n):
                aty[j] += row[j] * yi
    mx = [sum([a * b for a, b in zip(row, xs, strict=True)]) for row in problem.M.tolist()]
    cs = problem.c.tolist()
    stat = max(abs(a + b + c) for a, b, c in zip(mx, cs, aty, strict=True))
    scale = max(1.0, max(map(abs, mx)), max(map(abs, cs)), max(map(abs, aty)))
    values = (primal, stat, comp)
    if not all(math.isfinite(v) for v in values) or not all(math.isfinite(v) for v in xs):
        return _NOT_FINITE
    return KktResiduals(
        primal=primal,
        stationarity_rel=stat / scale,
        complementarity_rel=comp / (scale * max(1.0, max(map(abs, xs)))),
    )
