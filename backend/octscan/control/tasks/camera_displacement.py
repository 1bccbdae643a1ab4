"""Endoscope displacement limitation (Section IV-E): keep the camera near F_c0."""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import N_DOF, QuadraticTerm
from octscan.types import FloatArray

_M_C = np.diag([0.0, 0.0, 0.0, 1.0, 1.0])


def camera_displacement_term(q_cam_mm: FloatArray) -> QuadraticTerm:
    """Eq. (17): min ||t_c0_ck + Delta t_c0_ck||^2 with Delta t = [0_3x2 I_2] Delta q.

    M_c = diag(0, 0, 0, 1, 1) and c_c = [0, 0, 0, q_x, q_y].

    Args:
        q_cam_mm: current camera translation [q_x, q_y] in F_c0 (2,) [mm].
    """
    c = np.zeros(N_DOF)
    c[3:5] = q_cam_mm
    return QuadraticTerm(M=_M_C, c=c)
