"""The robot model used by the controller: instrument, channel exit, camera (Section III).

Frames (see docs/glossary.md): F_c0 the initial (virtual) camera, F_ck the current camera, which
only translates with respect to F_c0 (R_c0_ck = I, Section III-A), F_ch the channel exit, fixed
in F_ck, and F_OCT the imaging plane at the probe's lens, whose z axis is the probe direction n.

The configuration is q = [alpha_rad, beta_rad, d_mm, q_x_mm, q_y_mm] (Section II-B).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.endoscope import camera_translation
from octscan.kinematics.instrument import (
    InstrumentGeometry,
    direction_in_channel,
    point_in_channel,
)
from octscan.types import FloatArray

E_3x2 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
"""E of eq. (3): the camera translation [q_x, q_y] as a 3D displacement in F_c0."""


def channel_rotation(axis_ck: FloatArray) -> FloatArray:
    """R_ck_ch for a channel whose axis (z of F_ch) is ``axis_ck`` in F_ck.

    x of F_ch is the camera's x projected orthogonally to the axis, so that alpha = 0 bends the
    instrument towards the right of the image. Shape (3,) -> (3, 3).
    """
    z = np.asarray(axis_ck, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-9:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


@dataclass(frozen=True)
class ProbeKinematics:
    """Everything the controller needs about the probe at one configuration.

    Positions [mm], pixels [px]; Jacobian columns follow q = [alpha, beta, d, q_x, q_y] with
    units [rad, rad, mm, mm, mm].
    """

    q: FloatArray
    """Configuration (5,)."""
    t_c0_oct: FloatArray
    """Lens (imaging plane) position in F_c0 (3,)."""
    t_ck_oct: FloatArray
    """Lens position in the current camera F_ck (3,)."""
    n: FloatArray
    """Probe direction, z of F_OCT, unit (3,); the same in F_c0 and F_ck."""
    J_ins: FloatArray
    """d t_ck_oct / d q_ins (3, 3), eq. (2)."""
    J_r: FloatArray
    """[J_ins E] (3, 5): d t_c0_oct / d q, eq. (3)."""
    J_d: FloatArray
    """d n / d [alpha, beta] (3, 2), eq. (5)."""
    p_c0_px: FloatArray
    """Lens in the virtual camera image (F_c0) (2,)."""
    s_ck_px: FloatArray
    """Lens in the current camera image (F_ck) (2,): s_m of eq. (18)."""
    J: FloatArray
    """Image Jacobian L_s J_r (2, 5) [px/rad, px/mm], eq. (4)."""
    J_m_ins: FloatArray
    """Current-image Jacobian of the instrument L_s J_ins (2, 3), eq. (18)."""


@dataclass(frozen=True)
class RobotModel:
    """Geometry of the robot as the controller believes it to be."""

    camera: PinholeCamera
    instrument: InstrumentGeometry = field(default_factory=InstrumentGeometry)
    t_ck_ch: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Channel exit position in F_ck [mm] (3,)."""
    R_ck_ch: FloatArray = field(default_factory=lambda: np.eye(3))
    """Channel exit orientation in F_ck (3, 3)."""

    def point_ck(self, q_ins: FloatArray, sigma_mm: float) -> tuple[FloatArray, FloatArray]:
        """Position in F_ck of the instrument point at arc length sigma, and its Jacobian (3, 3)."""
        t_ch, jac_ch = point_in_channel(q_ins, sigma_mm, self.instrument)
        return self.t_ck_ch + self.R_ck_ch @ t_ch, self.R_ck_ch @ jac_ch

    def direction_ck(self, q_ins: FloatArray, sigma_mm: float) -> tuple[FloatArray, FloatArray]:
        """Tangent in F_ck at arc length sigma, and its Jacobian w.r.t. [alpha, beta] (3, 2)."""
        n_ch, jac_ch = direction_in_channel(q_ins, sigma_mm, self.instrument.bending_length_mm)
        return self.R_ck_ch @ n_ch, self.R_ck_ch @ jac_ch

    def frame_ck(self, q_ins: FloatArray, sigma_mm: float) -> FloatArray:
        """R_ck_oct-like body frame of the instrument at arc length sigma (3, 3), columns x, y, z.

        z is the tangent (the probe direction n on the probe); the frame is R_z(alpha) R_y(theta)
        of F_ch, theta = beta * min(sigma / s, 1) the bending angle reached at sigma, so that it
        turns with the instrument's rotation alpha: x lies in the bending plane, y is normal to it.
        At the lens this is the frame of the radial B-scan, whose A-line angle phi is measured
        about z from x (docs/glossary.md).
        """
        alpha = float(q_ins[0])
        ratio = min(sigma_mm / self.instrument.bending_length_mm, 1.0)
        theta = float(q_ins[1]) * ratio
        ca, sa = np.cos(alpha), np.sin(alpha)
        ct, st = np.cos(theta), np.sin(theta)
        R_ch = np.array([[ca * ct, -sa, ca * st], [sa * ct, ca, sa * st], [-st, 0.0, ct]])
        return np.asarray(self.R_ck_ch @ R_ch)

    def probe(self, q: FloatArray) -> ProbeKinematics:
        """Forward kinematics and Jacobians of the lens at configuration q (5,)."""
        q = np.asarray(q, dtype=float)
        q_ins = q[:3]
        sigma = self.instrument.lens_sigma_mm
        t_ck, J_ins = self.point_ck(q_ins, sigma)
        n, J_d = self.direction_ck(q_ins, sigma)
        t_c0 = t_ck + camera_translation(q[3:5])
        J_r = np.hstack([J_ins, E_3x2])
        L_c0 = self.camera.interaction_matrix(t_c0)
        L_ck = self.camera.interaction_matrix(t_ck)
        return ProbeKinematics(
            q=q,
            t_c0_oct=t_c0,
            t_ck_oct=t_ck,
            n=n,
            J_ins=J_ins,
            J_r=J_r,
            J_d=J_d,
            p_c0_px=self.camera.project(t_c0),
            s_ck_px=self.camera.project(t_ck),
            J=L_c0 @ J_r,
            J_m_ins=L_ck @ J_ins,
        )
