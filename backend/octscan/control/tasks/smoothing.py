"""Motion smoothing (issue 16): damp the change of Delta q from one step to the next.

Not in the paper. Under a disturbed normal (Table I) each step's m points elsewhere, and the
three primary tasks, which use four of the five DoFs exactly, answer every draw with a different
split of the motion over the joints: insertion d and the camera then jump between their step
bounds. This term is an acceleration penalty on the increments,

    min || W (Delta q_k - Delta q_k-1) ||^2,   W = diag(1 / Delta q_u),

i.e. M_s = W^T W and c_s = -W^T W Delta q_k-1. W makes the joints' units comparable: one step
bound's worth of change costs 1 on every joint. A steady motion (the same Delta q every step, as
along the circle) costs nothing; only its changes do, so the term low-passes the controller's
answer to per-step noise without slowing the scan down.
"""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import QuadraticTerm
from octscan.types import FloatArray


def smoothing_term(dq_previous: FloatArray, dq_scale: FloatArray) -> QuadraticTerm:
    """M_s = diag(1 / dq_scale^2) and c_s = -M_s Delta q_k-1.

    Args:
        dq_previous: the previous step's increment Delta q_k-1 (5,) [rad, rad, mm, mm, mm].
        dq_scale: per joint, the change of Delta q that costs 1 (5,), positive (the step
            bounds Delta q_u).
    """
    scale = np.asarray(dq_scale, dtype=float)
    if scale.shape != (5,) or not np.all(scale > 0):
        raise ValueError("dq_scale: needs 5 positive numbers")
    w = 1.0 / scale**2
    return QuadraticTerm(M=np.diag(w), c=-w * np.asarray(dq_previous, dtype=float))
