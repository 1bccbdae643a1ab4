"""Visibility constraint (Section IV-F): keep the probe inside a rectangle of the current image."""

from __future__ import annotations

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
