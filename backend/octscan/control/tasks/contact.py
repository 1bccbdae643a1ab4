"""Contact task (Section IV-D): approach the tissue along its normal at a speed set by eta."""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import QuadraticTerm
from octscan.types import FloatArray


def contact_term(J_r: FloatArray, m: FloatArray, eta_mm: float) -> QuadraticTerm:
    """Eqs. (15)-(16): min ||m^T J_r Delta q + eta||^2.

    M_d = J_r^T m m^T J_r and c_d = J_r^T m eta. A positive eta moves the probe by eta against m,
    i.e. towards the tissue (m points out of the tissue, towards the camera); a negative eta
    retracts it.

    Args:
        J_r: position Jacobian (3, 5), eq. (3).
        m: tissue normal (3,), unit.
        eta_mm: approach per step [mm], quantized by the contact state (Section IV-D).
    """
    g = J_r.T @ m
    return QuadraticTerm(M=np.outer(g, g), c=g * float(eta_mm))
