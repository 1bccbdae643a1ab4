"""Visibility constraint (Section IV-F): keep the probe inside a rectangle of the current image."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray


@dataclass(frozen=True)
class VisibilityRows:
    """S_l / N <= A_c Delta q <= S_u / N, A_c (2, 5) [px/rad, px/mm], bounds (2,) [px]."""

    A_c: FloatArray
    lower_px: FloatArray
    upper_px: FloatArray


def visibility_rows(
    J_m_ins: FloatArray,
    s_m_px: FloatArray,
    rect_px: tuple[float, float, float, float],
    horizon_steps: float,
    s_command_px: FloatArray | None = None,
) -> VisibilityRows:
    """Eq. (20): A_c = [J_m,ins 0_2x2], S_l = s_min - s_m,k, S_u = s_max - s_m,k, divided by N.

    The camera columns are zero: the probe moves with the camera, so a camera motion does not
    move it in the current image (Section IV-F).

    If the probe is already outside the rectangle, eq. (20) would demand a minimum motion
    inwards, which the velocity bounds may make infeasible. The bounds are then widened to
    include 0: the probe may stay or move back in, never further out.

    A robot whose joints lag its commands (a live robot's servos; the measured joint states
    behind the commanded q) will still move the probe by what it was commanded and has not yet
    done: ``s_command_px``, where the commanded configuration puts the probe, is then held to
    the same rectangle as the measured position (each bound the tighter of the two), so that
    the probe stays inside once the robot catches up, not only where the lagging measurement
    sees it.

    Args:
        J_m_ins: L_s J_ins in the current image (2, 3), eq. (18).
        s_m_px: the probe's current image position s_m,k (2,) [px].
        rect_px: (u_min, v_min, u_max, v_max) [px].
        horizon_steps: N > 1 of eq. (20).
        s_command_px: the probe's image position at the commanded configuration (2,) [px];
            None: the measured position alone.
    """
    A_c = np.zeros((2, 5))
    A_c[:, :3] = J_m_ins
    s_min = np.array([rect_px[0], rect_px[1]])
    s_max = np.array([rect_px[2], rect_px[3]])
    lower = (s_min - s_m_px) / horizon_steps
    upper = (s_max - s_m_px) / horizon_steps
    if s_command_px is not None:
        lower = np.maximum(lower, (s_min - s_command_px) / horizon_steps)
        upper = np.minimum(upper, (s_max - s_command_px) / horizon_steps)
    return VisibilityRows(
        A_c=A_c,
        lower_px=np.minimum(lower, 0.0),
        upper_px=np.maximum(upper, 0.0),
    )


EXCURSION_TOL_PX = 1e-6
"""An excursion within this of the allowed one holds it (round-off)."""
SCALE_HALVINGS = 12
"""Bisection steps of :func:`visibility_step_scale` (the scale to 2.4e-4 of the step)."""
PASSING_TOL_PX = 0.5
"""How far a configuration passed through between two commands may put the probe past the
allowed excursion [px] (the step's end may not): within the issue's 1 px, and a step along the
edge is not scaled down to nothing for a few milliseconds' 0.1 px."""
INSTRUMENT_JOINTS = (0, 1, 2)
"""alpha, beta, d: the joints that move the probe in the image (the camera carries the channel
with it, so q_x and q_y move the probe and the image together: J_m,ins is 2 x 3, eq. 18)."""


def excursion_px(p_px: FloatArray, rect_px: tuple[float, float, float, float]) -> float:
    """How far ``p_px`` (2,) lies outside the rectangle [px]: 0 inside or on it."""
    u, v = float(p_px[0]), float(p_px[1])
    u_min, v_min, u_max, v_max = rect_px
    return max(u_min - u, u - u_max, v_min - v, v - v_max, 0.0)


def passing_steps(dq: FloatArray) -> list[FloatArray]:
    """The steps a robot may pass through on its way from q to q + Delta q: the box's corners.

    Each joint's servo moves it towards its target at its own speed (twin/joint_control.py; a
    real robot's drives alike), so between two commands the instrument passes through any
    configuration of the joint-wise box between them, not along the straight line. For a
    linear image map the extremes over a box are at its corners: every non-empty subset of the
    instrument joints moved, the others not; the last is the step's end (all of them moved).
    """
    moving = [j for j in INSTRUMENT_JOINTS if dq[j] != 0.0]
    if not moving:
        return [np.array(dq, dtype=float)]
    corners = []
    for mask in range(1, 1 << len(moving)):
        corner = np.zeros_like(dq)
        for bit, j in enumerate(moving):
            if mask >> bit & 1:
                corner[j] = dq[j]
        corners.append(corner)
    return corners


def visibility_step_scale(
    points_at: Callable[[float], list[FloatArray]],
    start_px: FloatArray,
    rect_px: tuple[float, float, float, float],
) -> float:
    """The largest s in [0, 1] (to 2^-12) whose probe points ``points_at(s)`` eq. (20) allows.

    Eq. (20) bounds the image motion the Jacobian predicts at the step's end, J_m,ins Delta q.
    Within one step the kinematics curve, and the joints arrive one after another
    (:func:`passing_steps`): on the live circle held at its right edge, a step of 2 mm of
    insertion and 0.06 rad of bending took the true lens 0.8-2.2 px past the rectangle while the
    insertion had arrived and the bending had not. ``points_at(s)`` are the probe's image points
    [px] on the model at q plus each of those corners of s Delta q, the step's end last; the step
    is scaled back until the end is no further out than ``start_px`` (the probe at q; 0 when
    inside) and no corner more than ``PASSING_TOL_PX`` further: scaling towards 0
    keeps every constraint that Delta q = 0 satisfies, as the push bound's scaling does
    (limits/push.py).
    """
    allowed = excursion_px(start_px, rect_px) + EXCURSION_TOL_PX

    def holds(s: float) -> bool:
        points = points_at(s)
        end, passing = points[-1], points[:-1]
        return excursion_px(end, rect_px) <= allowed and all(
            excursion_px(p, rect_px) <= allowed + PASSING_TOL_PX for p in passing
        )

    if holds(1.0):
        return 1.0
    ok, bad = 0.0, 1.0
    for _ in range(SCALE_HALVINGS):
        mid = 0.5 * (ok + bad)
        if holds(mid):
            ok = mid
        else:
            bad = mid
    return ok


def clear_of_edges(
    start_px: FloatArray,
    J_m_ins: FloatArray,
    dq: FloatArray,
    rect_px: tuple[float, float, float, float],
) -> bool:
    """Whether no corner of the step can come near an edge: the nonlinear check is not needed.

    The linear reach of the step's corners (the sum of each instrument joint's |J Delta q_j|),
    doubled for the kinematics' curvature, plus 2 px, against the start's distance to each edge.
    """
    reach = np.abs(np.asarray(J_m_ins, dtype=float) @ np.diag(dq[: len(INSTRUMENT_JOINTS)]))
    margin = 2.0 * reach.sum(axis=1) + 2.0
    u, v = float(start_px[0]), float(start_px[1])
    u_min, v_min, u_max, v_max = rect_px
    return bool(min(u - u_min, u_max - u) > margin[0] and min(v - v_min, v_max - v) > margin[1])


EDGE_NAMES = ("left edge", "right edge", "top edge", "bottom edge")
"""The rectangle's sides in the order of the bounds they carry: u_min, u_max, v_min, v_max."""
REASON_OUTSIDE = "outside the visibility rectangle"
"""Why a desired point is skipped (Algorithm 1 with eq. 20, docs/interpretations.md)."""


def edges_crossed(p_px: FloatArray, rect_px: tuple[float, float, float, float]) -> tuple[str, ...]:
    """The sides of the rectangle that an image point ``p_px`` (2,) [px] lies beyond.

    Empty when the point is inside or on the rectangle (the bounds of eq. 19 are inclusive).
    """
    u, v = float(p_px[0]), float(p_px[1])
    u_min, v_min, u_max, v_max = rect_px
    beyond = (u < u_min, u > u_max, v < v_min, v > v_max)
    return tuple(name for name, out in zip(EDGE_NAMES, beyond, strict=True) if out)


def outside_reason(p_px: FloatArray, rect_px: tuple[float, float, float, float]) -> str:
    """'' if ``p_px`` is in the rectangle, else ``outside the visibility rectangle (right edge)``.

    A desired point outside the rectangle cannot be reached by a probe that eq. (20) keeps
    inside; the scan skips it with this reason (Algorithm 1's ScanProgress.skip).
    """
    edges = edges_crossed(p_px, rect_px)
    return f"{REASON_OUTSIDE} ({', '.join(edges)})" if edges else ""
