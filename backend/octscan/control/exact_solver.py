"""The exact dense solver: daqp's dual active-set method (Arnstrom, Bemporad, Axehill).

Used two ways by :mod:`octscan.control.verified_solver`: warm-started on the active set that
osqp identified (the polish: with the right set daqp only confirms it, in one iteration), and
cold when osqp gives nothing usable.
"""

from __future__ import annotations

import time

import daqp
import numpy as np

from octscan.control.osqp_solver import RawSolution
from octscan.control.qp import N_VISIBILITY_ROWS, QpProblem
from octscan.control.tasks.base import N_DOF

_DAQP_OPTIMAL = (1, 2)
"""daqp exit flags of an optimal solution (2: optimal, with a soft constraint touched)."""
_ACTIVE, _LOWER = 1, 2
"""daqp's constraint-state bits (``sense``): active, and active at its lower bound."""
_ORDER = np.r_[N_VISIBILITY_ROWS : N_VISIBILITY_ROWS + N_DOF, 0:N_VISIBILITY_ROWS]
"""Our rows in daqp's order: simple bounds first (our identity rows), then the general rows."""


def solve_exact(
    problem: QpProblem,
    upper_active: np.ndarray | None = None,
    lower_active: np.ndarray | None = None,
) -> RawSolution:
    """Solve ``problem`` with daqp, optionally warm-started on an active set (masks of 7 rows).

    Duals are returned in our row order with osqp's sign convention (y > 0 at an upper bound).
    ``iterations`` <= 1 means that the warm-start set was already optimal.
    """
    t0 = time.perf_counter()
    sense = np.zeros(problem.l.size, dtype=np.int32)
    if upper_active is not None and lower_active is not None:
        sense[upper_active[_ORDER]] = _ACTIVE
        sense[lower_active[_ORDER]] = _ACTIVE | _LOWER
    x, _fval, exitflag, info = daqp.solve(
        np.ascontiguousarray(problem.M),
        np.ascontiguousarray(problem.c),
        np.ascontiguousarray(problem.A[:N_VISIBILITY_ROWS]),
        np.ascontiguousarray(problem.u[_ORDER]),
        np.ascontiguousarray(problem.l[_ORDER]),
        sense,
    )
    lam = np.asarray(info["lam"], dtype=float)
    y = np.empty(problem.l.size)
    y[_ORDER] = lam
    return RawSolution(
        x=np.asarray(x, dtype=float),
        y=y,
        ok=int(exitflag) in _DAQP_OPTIMAL,
        status=f"daqp:{int(exitflag)}",
        iterations=int(info.get("iterations", 0)),
        solve_time_s=time.perf_counter() - t0,
    )
