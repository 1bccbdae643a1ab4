"""Active-set polishing: turn an approximate QP solution into the exact one it points at.

osqp's ADMM iterates identify which constraints bind long before they are accurate to the
precision this badly-conditioned QP needs (image terms ~1e5 px^2/mm^2 against the 1e-6
regularization). Given a guess of the active set W, the optimum solves the equality-constrained
KKT system

    [ M    A_W^T ] [ x   ]   [ -c  ]
    [ A_W  0     ] [ y_W ] = [ b_W ]

with b_W the active bound of each row in W. It is solved by LU with partial pivoting and refined
once with the same factors; the size of that correction bounds the error of x itself (a
relative stationarity residual alone does not: along a direction of curvature 1e-6 a residual of
1e-11 allows an error of 0.2). A guess can be off by a weakly active row (a visibility bound
whose multiplier is ~1e-6, because the cheap camera/regularization directions can satisfy it),
so the guess is corrected a few times, as a primal active-set method does: the most violated
row joins W, rows whose dual has the wrong sign leave it. The final pass is the KKT check of
:mod:`octscan.control.kkt`, done in place.

The kernel is compiled with numba: the QP has 5 variables and 7 rows, so in numpy the ~20 small
calls of a polish cost ~30 us in overhead for a few hundred flops; compiled, the whole polish
takes ~4 us and the verified solve fits the controller's time budget (docs/results.md). The
compiled code is cached next to this file (numba's ``cache=True``); the first call after an
install compiles it (a few seconds), ``scripts/bootstrap.sh`` does that once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from octscan.control.kkt import KktResiduals
from octscan.control.qp import QpProblem
from octscan.types import FloatArray

MAX_ROUNDS = 6
"""Active-set corrections before giving up on a guess."""


@njit(cache=True)
def _lu_factor(K: FloatArray) -> tuple[FloatArray, np.ndarray, bool]:
    """LU with partial pivoting, in place on a copy: (LU, row permutation, non-singular)."""
    n = K.shape[0]
    lu = K.copy()
    perm = np.arange(n)
    for k in range(n):
        p = k
        best = abs(lu[k, k])
        for i in range(k + 1, n):
            if abs(lu[i, k]) > best:
                best = abs(lu[i, k])
                p = i
        if best == 0.0:
            return lu, perm, False
        if p != k:
            for j in range(n):
                tmp = lu[k, j]
                lu[k, j] = lu[p, j]
                lu[p, j] = tmp
            tmp_i = perm[k]
            perm[k] = perm[p]
            perm[p] = tmp_i
        for i in range(k + 1, n):
            f = lu[i, k] / lu[k, k]
            lu[i, k] = f
            for j in range(k + 1, n):
                lu[i, j] -= f * lu[k, j]
    return lu, perm, True


@njit(cache=True)
def _lu_solve(lu: FloatArray, perm: np.ndarray, b: FloatArray) -> FloatArray:
    """Solve with the factors of :func:`_lu_factor`."""
    n = lu.shape[0]
    x = np.empty(n)
    for i in range(n):
        x[i] = b[perm[i]]
    for i in range(n):
        for j in range(i):
            x[i] -= lu[i, j] * x[j]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= lu[i, j] * x[j]
        x[i] /= lu[i, i]
    return x


@njit(cache=True)
def _polish_kernel(
    M: FloatArray,
    c: FloatArray,
    A: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    x0: FloatArray,
    y0: FloatArray,
    slack_tol: float,
    primal_tol: float,
) -> tuple[FloatArray, FloatArray, bool, float, float, float]:
    """(x, y, found, primal violation, relative stationarity, refinement correction)."""
    n = M.shape[0]
    m = A.shape[0]
    # The guess: a dual of the bound's sign that is not negligible, or an iterate within
    # slack_tol (relative) of the bound with no dual pointing away from it.
    ax = A @ x0
    y_floor = 1.0
    for i in range(m):
        y_floor = max(y_floor, abs(y0[i]))
    y_floor *= 1e-9
    up = np.zeros(m, dtype=np.bool_)
    lo = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        near_up = upper[i] - ax[i] <= slack_tol * (1.0 + abs(upper[i]))
        near_lo = ax[i] - lower[i] <= slack_tol * (1.0 + abs(lower[i]))
        up[i] = y0[i] > y_floor or (near_up and y0[i] >= 0.0)
        lo[i] = not up[i] and (y0[i] < -y_floor or (near_lo and y0[i] <= 0.0))
    x = np.zeros(n)
    y = np.zeros(m)
    rows = np.empty(m, dtype=np.int64)
    for _ in range(MAX_ROUNDS):
        k = 0
        for i in range(m):
            if up[i] or lo[i]:
                rows[k] = i
                k += 1
        size = n + k
        kkt = np.zeros((size, size))
        rhs = np.empty(size)
        for i in range(n):
            rhs[i] = -c[i]
            for j in range(n):
                kkt[i, j] = M[i, j]
        for r in range(k):
            i = rows[r]
            for j in range(n):
                kkt[j, n + r] = A[i, j]
                kkt[n + r, j] = A[i, j]
            rhs[n + r] = upper[i] if up[i] else lower[i]
        lu, perm, ok = _lu_factor(kkt)
        if not ok:
            return x, y, False, np.inf, np.inf, np.inf
        sol = _lu_solve(lu, perm, rhs)
        delta = _lu_solve(lu, perm, kkt @ sol - rhs)
        correction = 0.0
        for j in range(n):
            correction = max(correction, abs(delta[j]))
        sol -= delta
        x = sol[:n].copy()
        y = np.zeros(m)
        for r in range(k):
            y[rows[r]] = sol[n + r]
        ax = A @ x
        worst = -1
        worst_violation = primal_tol
        worst_is_up = False
        wrong = False
        primal = 0.0
        for i in range(m):
            over = ax[i] - upper[i]
            under = lower[i] - ax[i]
            primal = max(primal, over, under)
            if over > worst_violation:
                worst, worst_violation, worst_is_up = i, over, True
            elif under > worst_violation:
                worst, worst_violation, worst_is_up = i, under, False
            if (up[i] and y[i] < 0.0) or (lo[i] and y[i] > 0.0):
                up[i] = False
                lo[i] = False
                wrong = True
        if worst < 0 and not wrong:
            mx = M @ x
            aty = A.T @ y
            residual = 0.0
            scale = 1.0
            for j in range(n):
                residual = max(residual, abs(mx[j] + c[j] + aty[j]))
                scale = max(scale, abs(mx[j]), abs(c[j]), abs(aty[j]))
            ok = np.isfinite(residual) and np.isfinite(correction)
            return x, y, ok, primal, residual / scale, correction
        if worst >= 0:
            up[worst] = worst_is_up
            lo[worst] = not worst_is_up
    return x, y, False, np.inf, np.inf, np.inf


def polish(
    problem: QpProblem, x0: FloatArray, y0: FloatArray, slack_tol: float, primal_tol: float
) -> tuple[FloatArray, FloatArray, KktResiduals] | None:
    """The exact optimum near (x0, y0) and its KKT residuals, or None if not found.

    The returned pair satisfies primal feasibility (within ``primal_tol``) and the dual signs;
    complementarity is exact by construction (inactive rows carry y = 0, active rows sit on
    their bound); the residuals report the stationarity and the refinement correction.
    """
    x, y, found, primal, stationarity, correction = _polish_kernel(
        np.ascontiguousarray(problem.M, dtype=np.float64),
        np.ascontiguousarray(problem.c, dtype=np.float64),
        np.ascontiguousarray(problem.A, dtype=np.float64),
        np.ascontiguousarray(problem.l, dtype=np.float64),
        np.ascontiguousarray(problem.u, dtype=np.float64),
        np.ascontiguousarray(x0, dtype=np.float64),
        np.ascontiguousarray(y0, dtype=np.float64),
        float(slack_tol),
        float(primal_tol),
    )
    if not found:
        return None
    return x, y, KktResiduals(primal, stationarity, 0.0, correction)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel, on a small problem with a known answer."""
    M = np.eye(5)
    A = np.vstack([np.zeros((2, 5)), np.eye(5)])
    A[0, :2] = 1.0
    lower = np.r_[-10.0, -10.0, np.full(5, -1.0)]
    upper = np.r_[10.0, 10.0, np.full(5, 1.0)]
    problem = QpProblem(M=M, c=np.full(5, -2.0), A=A, l=lower, u=upper)
    out = polish(problem, np.ones(5), np.r_[0.0, 0.0, np.ones(5)], 1e-3, 1e-9)
    if out is None or not np.allclose(out[0], 1.0):
        raise RuntimeError("the compiled polish kernel gave a wrong answer on its self-test")
