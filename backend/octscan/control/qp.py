"""The QP of eq. (6): its data, and how the controller's terms build it.

Standard form (the one osqp takes)::

    minimize    1/2 x^T M x + c^T x
    subject to  l <= A x <= u

with x = Delta q (5,). The first two rows of A are the visibility constraint (eq. 20), the next
five the identity carrying the actuator bounds (eq. 8); with ``control.max_push_mm`` set, an
eighth row bounds the push past the tissue surface (limits/push.py, not in the paper). The
duals ``y`` of a solution follow osqp's sign: y_i > 0 when the upper bound u_i is active,
y_i < 0 when the lower bound l_i is, so that M x + c + A^T y = 0 at the optimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan.control.limits.push import PushRow
from octscan.control.limits.visibility import VisibilityRows
from octscan.control.tasks.base import N_DOF, QuadraticTerm
from octscan.types import FloatArray

N_VISIBILITY_ROWS = 2
N_ROWS = N_VISIBILITY_ROWS + N_DOF
"""Rows without the push bound (eqs. 8 and 20)."""
PUSH_ROW = N_ROWS
"""The index of the push bound's row, when there is one (limits/push.py)."""


@dataclass(frozen=True)
class Weights:
    """The chi of eq. (6); Section IV-H asks 0 < chi_a < chi_c << min(chi_o, chi_i, chi_d)."""

    orientation: float = 1.0
    image: float = 1.0
    depth: float = 1.0
    camera: float = 1e-5
    regularization: float = 1e-6
    smoothing: float = 0.0
    """Not in eq. (6): the damping of Delta q changes (tasks/smoothing.py); 0 leaves it out."""


@dataclass(frozen=True)
class QpProblem:
    """min 1/2 x^T M x + c^T x  s.t.  l <= A x <= u;  M (5, 5), c (5,), A (7, 5), l, u (7,).

    With the push bound, A (8, 5), l, u (8,): its row last (``PUSH_ROW``).
    """

    M: FloatArray
    c: FloatArray
    A: FloatArray
    l: FloatArray
    u: FloatArray

    def objective(self, x: FloatArray) -> float:
        """1/2 x^T M x + c^T x."""
        return float(0.5 * x @ self.M @ x + self.c @ x)

    @property
    def box_lower(self) -> FloatArray:
        """Delta q_l (5,)."""
        return self.l[N_VISIBILITY_ROWS:N_ROWS]

    @property
    def box_upper(self) -> FloatArray:
        """Delta q_u (5,)."""
        return self.u[N_VISIBILITY_ROWS:N_ROWS]

    @property
    def general_rows(self) -> list[int]:
        """The rows other than the box: eq. (20)'s, and the push bound's when there is one."""
        return [*range(N_VISIBILITY_ROWS), *range(N_ROWS, self.l.size)]


@dataclass(frozen=True)
class QpTerms:
    """The five objective terms of eq. (6), before weighting."""

    orientation: QuadraticTerm
    image: QuadraticTerm
    depth: QuadraticTerm
    camera: QuadraticTerm
    regularization: QuadraticTerm
    smoothing: QuadraticTerm | None = None
    """The damping of Delta q changes (tasks/smoothing.py), weighted by ``Weights.smoothing``."""


def build_qp(
    terms: QpTerms,
    weights: Weights,
    visibility: VisibilityRows,
    dq_lower: FloatArray,
    dq_upper: FloatArray,
    push: PushRow | None = None,
) -> QpProblem:
    """Eq. (6): M = sum chi_j M_j, c = sum chi_j c_j, with constraints (20) and (8).

    The smoothing term, when given, is one more (M, c) pair with its own weight; the push bound,
    when given, one more row after the box.
    """
    weighted = [
        (weights.orientation, terms.orientation),
        (weights.image, terms.image),
        (weights.depth, terms.depth),
        (weights.camera, terms.camera),
        (weights.regularization, terms.regularization),
    ]
    if terms.smoothing is not None and weights.smoothing > 0:
        weighted.append((weights.smoothing, terms.smoothing))
    M = np.zeros((N_DOF, N_DOF))
    c = np.zeros(N_DOF)
    for chi, term in weighted:
        M += chi * term.M
        c += chi * term.c
    A = np.vstack([visibility.A_c, np.eye(N_DOF)])
    lower = np.concatenate([visibility.lower_px, dq_lower])
    upper = np.concatenate([visibility.upper_px, dq_upper])
    if push is not None:
        A = np.vstack([A, push.a])
        lower = np.append(lower, push.lower_mm)
        upper = np.append(upper, push.upper_mm)
    return QpProblem(M=0.5 * (M + M.T), c=c, A=A, l=lower, u=upper)
