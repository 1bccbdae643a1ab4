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
) -> VisibilityRows:
    """Eq. (20): A_c = [J_m,ins 0_2x2], S_l = s_min - s_m,k, S_u = s_max - s_m,k, divided by N.

    The camera columns are zero: the probe moves with the camera, so a camera motion does not
    move it in the current image (Section IV-F).

    If the probe is already outside the rectangle, eq. (20) would demand a minimum motion
    inwards, which the velocity bounds may make infeasible. The bounds are then widened to
    include 0: the probe may stay or move back in, never further out.

    Args:
        J_m_ins: L_s J_ins in the current image (2, 3), eq. (18).
        s_m_px: the probe's current image position s_m,k (2,) [px].
        rect_px: (u_min, v_min, u_max, v_max) [px].
        horizon_steps: N > 1 of eq. (20).
    """
    A_c = np.zeros((2, 5))
    A_c[:, :3] = J_m_ins
    s_min = np.array([rect_px[0], rect_px[1]])
    s_max = np.array([rect_px[2], rect_px[3]])
    return VisibilityRows(
        A_c=A_c,
        lower_px=np.minimum((s_min - s_m_px) / horizon_steps, 0.0),
        upper_px=np.maximum((s_max - s_m_px) / horizon_steps, 0.0),
    )
