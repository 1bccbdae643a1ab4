"""What holds the controller back at a desired point, in words: the QP's active rows named.

The path check (:mod:`octscan.scan.path_check`) says it of each point its dry run could not
reach; a scan that stalls (:class:`~octscan.scan.stepper.ScanStepper`, ``control.stall_timeout_s``)
says it of the point it stalled at. Both give the same words from the same inputs, the QP
duals of the last steps aimed at the point, the commanded q after them and Algorithm 1's
thresholds (line 14) after the last one:

1. a joint at the end of its range whose bound is active in the QP (eq. 8):
   ``joint limit: q_x min``;
2. an active visibility row (eq. 20): ``visibility: the probe leaves the rectangle (left edge)``;
   the push bound's row (limits/push.py): ``push bound: the lens at control.max_push_mm past
   the tissue``;
3. otherwise the thresholds that failed at the last step: ``orientation not reached
   (|n.m| > e_o,t)``, ``image position not reached (e_i > e_i,t)``, ``no contact``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

from octscan.control.algorithm1 import Thresholds
from octscan.control.qp import N_ROWS, N_VISIBILITY_ROWS
from octscan.types import FloatArray

QP_ROW_NAMES = ("visibility_u", "visibility_v", "alpha", "beta", "d", "q_x", "q_y", "push")
"""The rows of the QP's A (octscan.control.qp): eq. (20)'s two rows, the bounds of Delta q, then
the push bound (``control.max_push_mm``, limits/push.py) when set. The same names as
``octscan.controller.telemetry.CONSTRAINT_NAMES`` (a test keeps them so)."""

JOINT_NAMES = QP_ROW_NAMES[N_VISIBILITY_ROWS:N_ROWS]
"""q = [alpha, beta, d, q_x, q_y]."""

VISIBILITY_EDGES = {
    "visibility_u_min": "left edge",
    "visibility_u_max": "right edge",
    "visibility_v_min": "top edge",
    "visibility_v_max": "bottom edge",
}
"""Which side of the image rectangle each visibility row's bound is."""

DUAL_TOL = 1e-9
"""A row whose multiplier exceeds this is active (as the service's telemetry counts it)."""
AT_BOUND_TOL = 1e-6
"""A joint within this fraction of its range from a bound is at that bound."""
REASON_WINDOW_STEPS = 10
"""The last steps at a point whose active constraints give its reason."""

REASON_ORIENTATION = "orientation not reached (|n.m| > e_o,t)"
REASON_IMAGE = "image position not reached (e_i > e_i,t)"
REASON_NO_CONTACT = "no contact"
REASON_VISIBILITY = "visibility: the probe leaves the rectangle"
REASON_PUSH = "push bound: the lens at control.max_push_mm past the tissue"
THRESHOLD_REASONS = {
    "orientation": REASON_ORIENTATION,
    "image": REASON_IMAGE,
    "contact": REASON_NO_CONTACT,
}
"""The reason for each threshold of Algorithm 1's line 14 that failed."""


def active_rows(y: FloatArray) -> tuple[str, ...]:
    """QP rows with a non-zero multiplier, with their side (osqp's sign: > 0 upper)."""
    return tuple(
        f"{name}_{'max' if value > 0 else 'min'}"
        for name, value in zip(QP_ROW_NAMES, np.asarray(y, dtype=float), strict=False)
        if abs(value) > DUAL_TOL
    )


def limiting_rows(window: Sequence[tuple[str, ...]]) -> tuple[str, ...]:
    """The rows active in at least half of the steps of ``window`` (each step's active rows)."""
    counts = Counter(name for rows in window for name in rows)
    n = len(window)
    return tuple(
        name
        for name in (f"{row}_{side}" for row in QP_ROW_NAMES for side in ("min", "max"))
        if 2 * counts[name] >= n > 0
    )


def failed_thresholds(
    thresholds: Thresholds, orientation_err: float, image_err_px: float, contact: bool
) -> tuple[str, ...]:
    """The thresholds of Algorithm 1's line 14 not held: ``orientation``, ``image``, ``contact``."""
    return tuple(
        name
        for name, ok in (
            ("orientation", orientation_err < thresholds.orientation),
            ("image", image_err_px < thresholds.image_px),
            ("contact", contact),
        )
        if not ok
    )


def holding_back(
    q_end: FloatArray,
    q_min: FloatArray,
    q_max: FloatArray,
    limiting: Sequence[str],
    failed: Sequence[str],
    steps: int,
) -> str:
    """What held a point back (see the module docstring): limits first, then the thresholds.

    ``q_end``: the commanded q after the last step; ``limiting``: :func:`limiting_rows` of the
    last steps; ``failed``: :func:`failed_thresholds` after the last step; ``steps``: the steps
    aimed at the point (the words when nothing else is to blame).
    """
    q_end, q_min, q_max = (np.asarray(v, dtype=float) for v in (q_end, q_min, q_max))
    span = q_max - q_min
    joints = []
    for i, name in enumerate(JOINT_NAMES):
        # Active at a position bound, not merely at the per-step velocity bound.
        at_min = q_end[i] - q_min[i] <= AT_BOUND_TOL * span[i]
        at_max = q_max[i] - q_end[i] <= AT_BOUND_TOL * span[i]
        if at_min and f"{name}_min" in limiting:
            joints.append(f"{name} min")
        if at_max and f"{name}_max" in limiting:
            joints.append(f"{name} max")
    parts = []
    if joints:
        parts.append("joint limit: " + ", ".join(joints))
    edges = [VISIBILITY_EDGES[n] for n in limiting if n in VISIBILITY_EDGES]
    if edges:
        parts.append(f"{REASON_VISIBILITY} ({', '.join(edges)})")
    if "push_max" in limiting:
        parts.append(REASON_PUSH)
    if not parts:
        parts = [THRESHOLD_REASONS[name] for name in failed]
    return "; ".join(parts) if parts else f"not reached within {steps} steps"
