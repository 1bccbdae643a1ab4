"""Why the probe is not moving, in plain words, for the console.

The control step's QP (eq. 6) returns Delta q; when it is (nearly) zero the operator wants to
know why: a joint is at the end of its range (eq. 8's bounds active), the probe would leave the
visibility rectangle (eq. 20's rows active), the controller is waiting for contact, the QP fell
back to holding, or every task error already sits where the weights balance it. Pure functions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from octscan.scan.path_check import VISIBILITY_EDGES
from octscan.types import FloatArray

JOINT_WORDS = {
    "alpha": "rotation \u03b1",
    "beta": "bending \u03b2",
    "d": "insertion d",
    "q_x": "endoscope q_x",
    "q_y": "endoscope q_y",
}
"""The QP's joint rows (runtime.CONSTRAINT_NAMES) as the operator knows the joints."""

JOINT_INDEX = {"alpha": 0, "beta": 1, "d": 2, "q_x": 3, "q_y": 4}

EDGE_WORDS = VISIBILITY_EDGES
"""Which side of the image rectangle each visibility row's bound is (the path check's words)."""

STILL_RAD = 1e-4
"""|Delta alpha|, |Delta beta| below this [rad per step] count as not moving."""
STILL_MM = 1e-3
"""|Delta d|, |Delta q_x|, |Delta q_y| below this [mm per step] count as not moving."""
RANGE_MARGIN = 1e-3
"""A joint this close to q_min or q_max [rad or mm] is at the end of its range."""


def is_still(dq: Sequence[float]) -> bool:
    """Whether one step's Delta q = [alpha_rad, beta_rad, d_mm, qx_mm, qy_mm] moves nothing."""
    d = np.abs(np.asarray(dq, dtype=float))
    if d.shape != (5,) or not np.all(np.isfinite(d)):
        return True
    return bool(np.all(d[:2] < STILL_RAD) and np.all(d[2:] < STILL_MM))


def why_still(
    dq: Sequence[float],
    active: Sequence[str],
    q: FloatArray,
    q_min: FloatArray,
    q_max: FloatArray,
    *,
    qp_source: str,
    tracking: bool,
    contact_state: int,
    thresholds_held: bool,
) -> str | None:
    """Plain words for a step that moved nothing (None when it moved).

    The first cause that applies, in this order: the QP held (no solution), a joint at the end
    of its range with its bound active, the visibility rectangle, waiting for contact in
    tracking, every threshold held, and otherwise the weighted tasks balancing each other.
    """
    if not is_still(dq):
        return None
    if qp_source == "hold":
        return "holding: the QP had no usable solution this step"
    q, lo, hi = (np.asarray(v, dtype=float) for v in (q, q_min, q_max))
    limits = []
    for name in active:
        joint, _, side = name.rpartition("_")
        if joint in JOINT_INDEX:
            i = JOINT_INDEX[joint]
            at_end = q[i] >= hi[i] - RANGE_MARGIN if side == "max" else q[i] <= lo[i] + RANGE_MARGIN
            if at_end:
                limits.append(f"{JOINT_WORDS[joint]} {side}")
    if limits:
        return "joint limit reached: " + ", ".join(limits)
    edges = [EDGE_WORDS[name] for name in active if name in EDGE_WORDS]
    if edges:
        return "visibility: the probe would leave the rectangle (" + ", ".join(edges) + ")"
    if tracking and contact_state != 3:
        return "waiting for contact"
    if thresholds_held:
        return "on target: every threshold held"
    return "the tasks balance: no motion lowers the weighted errors (check the weights)"
