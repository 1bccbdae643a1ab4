"""The exact fallback: a dense dual active-set solve with daqp (Arnstrom et al.).

Its answer is then polished like osqp's (:mod:`octscan.control.polish`): the KKT system on its
active set is solved and refined, which both checks it and removes daqp's own tolerances.
That polish is also why daqp keeps its default proximal regularization: on an ill-conditioned M
(cond ~1e11, e.g. with a heavier image weight) it then returns a regularized, inexact optimum
flagged optimal, but with the right active set, which the polish turns into the exact answer;
without it (``eps_prox=0``) daqp refuses those problems and the steps would hold.
"""

from __future__ import annotations

import time

import daqp
import numpy as np

from octscan.control.osqp_solver import RawSolution
from octscan.control.qp import N_ROWS, N_VISIBILITY_ROWS, QpProblem
from octscan.control.tasks.base import N_DOF

_DAQP_OPTIMAL = (1, 2)
"""daqp exit flags of an optimal solution (2: optimal, with a soft constraint touched)."""


def solve_exact(problem: QpProblem) -> RawSolution:
    """Solve ``problem`` with daqp; duals returned with osqp's sign convention.

    daqp takes the simple bounds first (the last five rows of our A are the identity), then the
    general rows (eq. 20's, and the push bound's when there is one).
    """
    t0 = time.perf_counter()
    general = problem.general_rows
    A_general = np.ascontiguousarray(problem.A[general])
    upper = np.concatenate([problem.box_upper, problem.u[general]])
    lower = np.concatenate([problem.box_lower, problem.l[general]])
    sense = np.zeros(upper.size, dtype=np.int32)
    x, _fval, exitflag, info = daqp.solve(
        np.ascontiguousarray(problem.M),
        np.ascontiguousarray(problem.c),
        A_general,
        upper,
        lower,
        sense,
    )
    lam = np.asarray(info["lam"], dtype=float)
    y = np.zeros(problem.l.size)
    y[N_VISIBILITY_ROWS:N_ROWS] = lam[:N_DOF]
    y[general] = lam[N_DOF:]
    return RawSolution(
        x=np.asarray(x, dtype=float),
        y=y,
        ok=int(exitflag) in _DAQP_OPTIMAL,
        status=f"daqp:{int(exitflag)}",
        iterations=int(info.get("iterations", 0)),
        solve_time_s=time.perf_counter() - t0,
    )
