"""The osqp backend: one workspace set up on the first step and updated in place after.

The sparsity patterns are fixed once: the upper triangle of M (15 entries) and A with its
visibility rows on the three instrument columns plus the identity (11 entries), and the push
bound's row on all five columns when the problem has one (16). Structural zeros
that happen to be numerically zero stay in the pattern, so ``update`` never changes the shape.
osqp keeps its last primal-dual pair, which warm-starts the next solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from octscan.control.qp import N_ROWS, N_VISIBILITY_ROWS, QpProblem
from octscan.control.tasks.base import N_DOF
from octscan.types import FloatArray

_USABLE = frozenset(
    int(status)
    for status in (
        osqp.SolverStatus.OSQP_SOLVED,
        osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
        osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
        osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED,
    )
)
"""Statuses whose iterate is worth polishing (infeasibility certificates are not)."""


@dataclass(frozen=True)
class OsqpSettings:
    """The osqp settings the controller uses (see docs/controller.md).

    osqp's own polishing is off: octscan polishes every answer itself on the active set that
    osqp's iterate identifies (:mod:`octscan.control.polish`), which also works when osqp stops
    at its iteration limit, and checks the result in the same pass.
    """

    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 100
    check_termination: int = 10


@dataclass(frozen=True)
class RawSolution:
    """What a backend returned: x (5,), y (one per row of A), its status and cost."""

    x: FloatArray
    y: FloatArray
    ok: bool
    status: str
    iterations: int
    solve_time_s: float


def _pattern(
    push_row: bool,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rows, cols, indptr) of triu(M) and of A, in CSC (column-major) order."""
    p_rows, p_cols, p_ptr = [], [], [0]
    for j in range(N_DOF):
        for i in range(j + 1):
            p_rows.append(i)
            p_cols.append(j)
        p_ptr.append(len(p_rows))
    a_rows, a_cols, a_ptr = [], [], [0]
    for j in range(N_DOF):
        if j < 3:
            for i in range(N_VISIBILITY_ROWS):
                a_rows.append(i)
                a_cols.append(j)
        a_rows.append(N_VISIBILITY_ROWS + j)
        a_cols.append(j)
        if push_row:
            a_rows.append(N_ROWS)
            a_cols.append(j)
        a_ptr.append(len(a_rows))
    as_arrays = (np.array(p_rows), np.array(p_cols), np.array(p_ptr))
    return as_arrays, (np.array(a_rows), np.array(a_cols), np.array(a_ptr))


_PATTERNS = {N_ROWS: _pattern(False), N_ROWS + 1: _pattern(True)}
"""The patterns by the problem's number of rows (without and with the push bound)."""


class OsqpQpSolver:
    """osqp, set up once and updated every step."""

    def __init__(self, settings: OsqpSettings | None = None) -> None:
        self.settings = settings or OsqpSettings()
        self._solver: osqp.OSQP | None = None
        self._rows = 0
        """The number of rows the workspace was set up for."""

    def _setup(self, problem: QpProblem) -> None:
        rows = problem.l.size
        (pr, pc, pp), (ar, ac, ap) = _PATTERNS[rows]
        P = sp.csc_matrix((problem.M[pr, pc], pr, pp), shape=(N_DOF, N_DOF))
        A = sp.csc_matrix((problem.A[ar, ac], ar, ap), shape=(rows, N_DOF))
        self._rows = rows
        s = self.settings
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            problem.c,
            A,
            problem.l,
            problem.u,
            verbose=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            polishing=False,
            check_termination=s.check_termination,
            warm_starting=True,
        )

    def solve(self, problem: QpProblem) -> RawSolution:
        """Update the workspace with ``problem`` and solve it."""
        t0 = time.perf_counter()
        if self._solver is None or problem.l.size != self._rows:
            self._setup(problem)
        else:
            (pr, pc, _), (ar, ac, _) = _PATTERNS[self._rows]
            # The workspace object's own update skips osqp.OSQP.update's bookkeeping for
            # derivatives, which the controller does not use.
            inner = self._solver._solver
            inner.update_data_vec(q=problem.c, l=problem.l, u=problem.u)
            inner.update_data_mat(
                P_x=np.ascontiguousarray(problem.M[pr, pc]),
                P_i=None,
                A_x=np.ascontiguousarray(problem.A[ar, ac]),
                A_i=None,
            )
        inner = self._solver._solver  # type: ignore[union-attr]
        inner.solve()
        info = inner.info
        ok = info.status_val in _USABLE
        return RawSolution(
            x=np.array(inner.solution.x),
            y=np.array(inner.solution.y),
            ok=ok,
            status=str(info.status),
            iterations=int(info.iter),
            solve_time_s=time.perf_counter() - t0,
        )
