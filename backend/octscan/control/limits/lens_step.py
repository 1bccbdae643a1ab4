"""A bound on the lens' motion along the tissue per step: ||(I - m m^T) J_r Delta q|| <= b.

Sub-points (control/sub_points.py) advance the desired point by at most b per tracking step, so
that consecutive B-scans are about b apart on the tissue. Through the images the registered
estimate of the probe jumps from step to step (a marker updated or not, each registration a
little different), the image task chases those jumps, and the lens with it: with b = 0.1 mm the
true lens moved 0.16 mm median, 0.54 p95 per tracking step on the circle while the desired
point moved 0.091 (docs/results.md, B-scan spacing). The jumps are in the commands, so a bound
on the commanded motion bounds the true one up to the model's error.

The bound is applied to the verified QP answer as a step-length limit: Delta q is scaled by
min(1, b / ||(I - m m^T) J_r Delta q||). Scaling towards 0 keeps every constraint of eq. (6)
that Delta q = 0 satisfies (the box of eq. 18 around a command inside its limits, the
visibility rows with the probe inside the rectangle), and keeps the step's direction, so the
depth and orientation tasks are slowed by the same factor rather than traded against the motion
along the tissue. (Rows in the QP, a polygon of the tangent motion, would keep the optimality
of the other tasks, at the price of a QP of other dimensions than eqs. (18)-(20) give it.)
"""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


def tangent_motion_mm(J_r: FloatArray, m: FloatArray, dq: FloatArray) -> float:
    """||(I - m m^T) J_r Delta q||: the lens' predicted motion along the tissue [mm]."""
    v = np.asarray(J_r, dtype=float) @ np.asarray(dq, dtype=float)
    mm = np.asarray(m, dtype=float)
    return float(np.linalg.norm(v - mm * float(mm @ v)))


def limit_lens_step(J_r: FloatArray, m: FloatArray, dq: FloatArray, bound_mm: float) -> FloatArray:
    """Delta q scaled so that the lens moves at most ``bound_mm`` along the tissue (module doc)."""
    if not bound_mm > 0:
        raise ValueError(f"bound_mm must be > 0, got {bound_mm}")
    step = np.asarray(dq, dtype=float)
    moved = tangent_motion_mm(J_r, m, step)
    if moved <= bound_mm:
        return step
    return step * (bound_mm / moved)
