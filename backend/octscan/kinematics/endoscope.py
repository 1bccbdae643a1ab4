"""The main endoscope carrying the camera (Section III-A).

The camera tip moves, for small deflections, by a translation in the x-y plane of F_c0 (eq. 1):
Delta t_c0_ck = J_c Delta q_m, with J_c constant (3 x 2) and q_m = [q_c1, q_c2] the displacements
of the two tendon pairs [mm]. The controller works with the camera translation q_x, q_y [mm]
directly; the mapping module (:mod:`octscan.kinematics.mapping`) turns them into tendons.
"""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


def straight_jc(bending_length_mm: float, tendon_offset_mm: float) -> FloatArray:
    """J_c estimated around the straight configuration from the constant-curvature model.

    A section of length L bent by theta has its tip displaced laterally by L (1 - cos theta) /
    theta, whose slope at theta = 0 is L / 2; pulling a tendon at distance r from the neutral axis
    by Delta l bends it by theta = Delta l / r. Hence dt/dq = L / (2 r) on each axis, and no
    motion along the optical axis (Section III-A neglects the depth change).

    Returns:
        J_c, shape (3, 2) [mm of camera / mm of tendon].
    """
    gain = bending_length_mm / (2.0 * tendon_offset_mm)
    return np.array([[gain, 0.0], [0.0, gain], [0.0, 0.0]])


def camera_translation(q_cam_mm: FloatArray) -> FloatArray:
    """t_c0_ck = [q_x, q_y, 0]: position of the current camera in F_c0 [mm], shape (2,)->(3,)."""
    return np.array([float(q_cam_mm[0]), float(q_cam_mm[1]), 0.0])
