"""Image position task (Section IV-C): bring the probe's image position onto the desired one."""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import QuadraticTerm
from octscan.types import FloatArray


def image_position_term(J: FloatArray, image_error_px: FloatArray) -> QuadraticTerm:
    """Eqs. (11)-(12): min ||J Delta q + p_i,k - p_i,d||^2.

    M_i = J^T J and c_i = J^T (p_i,k - p_i,d).

    Args:
        J: image Jacobian L_s J_r (2, 5) [px/rad, px/mm], eq. (4).
        image_error_px: p_i,k - p_i,d (2,) [px]; measured on the current image (Remark 1).
    """
    return QuadraticTerm(M=J.T @ J, c=J.T @ np.asarray(image_error_px, dtype=float))
