"""Actuator constraints (Section IV-G): position range and per-step velocity, eq. (8)."""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


def increment_bounds(
    q: FloatArray, q_min: FloatArray, q_max: FloatArray, dq_min: FloatArray, dq_max: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Delta q in [q_min - q, q_max - q] intersected with [dq_min, dq_max].

    The intersection of two intervals [a, b] and [c, e] is [max(a, c), min(b, e)]. The paper
    writes Delta q_l = min(q_v,min, q_min - q), which would take the union's lower end and let
    a joint leave its range; the lower bound needs the max.

    If q is already outside its range (a joint pushed past its limit), the position interval
    lies entirely on one side of 0; the bounds are then widened to include 0 so that holding
    still stays feasible and the QP moves back towards the range at most at the velocity limit.

    All arrays (5,) in the units of q; returns (Delta q_l, Delta q_u).
    """
    lower = np.maximum(dq_min, q_min - q)
    upper = np.minimum(dq_max, q_max - q)
    return np.minimum(lower, 0.0), np.maximum(upper, 0.0)
