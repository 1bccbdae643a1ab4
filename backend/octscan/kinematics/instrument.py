"""Constant-curvature kinematics of the flexible instrument and its OCT probe (Section III-B).

The instrument leaves the endoscope channel at the frame F_ch (z along the channel axis). Its
configuration is q_ins = [alpha, beta, d]:

- ``d`` [mm]: length of the straight shaft outside the channel, before the bending section;
- ``alpha`` [rad]: rotation of the instrument about the channel axis (z of F_ch); it sets the
  plane in which the section bends (the x-z plane of F_ch rotated by alpha);
- ``beta`` [rad]: total bending angle of the section of length s = 18.5 mm, bent at constant
  curvature beta / s (Webster and Jones, ref. [13] of the paper).

The OCT probe sticks out straight from the tip of the bending section; its imaging plane (the
radial B-scan) is at the lens, ``probe_length_mm`` = 25 mm beyond the section. A point of the
instrument is named by its arc length ``sigma_mm`` from the base of the bending section: points
with sigma <= s lie on the arc, points beyond on the probe.

The formulas contain sin(b)/b and (1 - cos b)/b; near the straight configuration (b -> 0) they and
their derivatives are evaluated by Taylor series so that positions and Jacobians stay finite and
accurate (see :func:`_sinc_terms`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray

_SERIES_BELOW_RAD = 1e-2
"""Below this |angle| the series replace the closed forms (their truncation error is < 1e-16)."""


def _sinc_terms(b: float) -> tuple[float, float, float, float]:
    """Return f1 = sin(b)/b, f2 = (1 - cos b)/b and their derivatives df1/db, df2/db."""
    if abs(b) < _SERIES_BELOW_RAD:
        b2 = b * b
        f1 = 1.0 - b2 / 6.0 + b2 * b2 / 120.0
        f2 = b / 2.0 - b * b2 / 24.0 + b * b2 * b2 / 720.0
        df1 = -b / 3.0 + b * b2 / 30.0 - b * b2 * b2 / 840.0
        df2 = 0.5 - b2 / 8.0 + b2 * b2 / 144.0
        return f1, f2, df1, df2
    s, c = math.sin(b), math.cos(b)
    f1 = s / b
    f2 = (1.0 - c) / b
    df1 = (b * c - s) / (b * b)
    df2 = (b * s - (1.0 - c)) / (b * b)
    return f1, f2, df1, df2


@dataclass(frozen=True)
class InstrumentGeometry:
    """Lengths of the instrument [mm]."""

    bending_length_mm: float = 18.5
    """s: length of the bending section (Section II-A)."""
    probe_length_mm: float = 25.0
    """Distance from the tip of the bending section to the OCT lens (the imaging plane)."""

    @property
    def lens_sigma_mm(self) -> float:
        """Arc length of the OCT lens from the base of the bending section [mm]."""
        return self.bending_length_mm + self.probe_length_mm


def _local_point(beta_rad: float, sigma_mm: float, s_mm: float) -> tuple[FloatArray, FloatArray]:
    """Position in the bending plane (before the alpha rotation and the shaft) and its d/dbeta.

    Returns (a, da_dbeta), each of shape (3,) [mm], [mm/rad]; y is always 0.
    """
    if sigma_mm <= s_mm:
        # On the arc: the bending angle reached at sigma is theta = beta * sigma / s.
        ratio = sigma_mm / s_mm
        theta = beta_rad * ratio
        f1, f2, df1, df2 = _sinc_terms(theta)
        a = np.array([sigma_mm * f2, 0.0, sigma_mm * f1])
        da = np.array([sigma_mm * ratio * df2, 0.0, sigma_mm * ratio * df1])
        return a, da
    ell = sigma_mm - s_mm
    f1, f2, df1, df2 = _sinc_terms(beta_rad)
    sb, cb = math.sin(beta_rad), math.cos(beta_rad)
    a = np.array([s_mm * f2 + ell * sb, 0.0, s_mm * f1 + ell * cb])
    da = np.array([s_mm * df2 + ell * cb, 0.0, s_mm * df1 - ell * sb])
    return a, da


def point_in_channel(
    q_ins: FloatArray, sigma_mm: float, geometry: InstrumentGeometry
) -> tuple[FloatArray, FloatArray]:
    """Position of an instrument point in F_ch and its Jacobian d(position)/d(q_ins).

    Args:
        q_ins: [alpha_rad, beta_rad, d_mm], shape (3,).
        sigma_mm: arc length of the point from the base of the bending section [mm], >= 0.
        geometry: instrument lengths.

    Returns:
        (t_ch_point (3,) [mm], J (3, 3) with columns [mm/rad, mm/rad, mm/mm]).
    """
    alpha, beta, d = float(q_ins[0]), float(q_ins[1]), float(q_ins[2])
    a, da = _local_point(beta, sigma_mm, geometry.bending_length_mm)
    ca, sa = math.cos(alpha), math.sin(alpha)
    # R_z(alpha) a, with a_y = 0.
    t = np.array([ca * a[0], sa * a[0], a[2] + d])
    jac = np.array(
        [
            [-sa * a[0], ca * da[0], 0.0],
            [ca * a[0], sa * da[0], 0.0],
            [0.0, da[2], 1.0],
        ]
    )
    return t, jac


def direction_in_channel(
    q_ins: FloatArray, sigma_mm: float, s_mm: float
) -> tuple[FloatArray, FloatArray]:
    """Unit tangent of the instrument at arc length sigma, in F_ch, and d/d[alpha, beta].

    For a point on the probe (sigma >= s) this is the probe direction n of Section III-B.

    Returns:
        (n_ch (3,), J_d (3, 2) [1/rad]): eq. (5)'s J_d = dn/dq_d with q_d = [alpha, beta].
    """
    alpha, beta = float(q_ins[0]), float(q_ins[1])
    ratio = min(sigma_mm / s_mm, 1.0)
    theta = beta * ratio
    st, ct = math.sin(theta), math.cos(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    n = np.array([ca * st, sa * st, ct])
    jac = np.array(
        [
            [-sa * st, ratio * ca * ct],
            [ca * st, ratio * sa * ct],
            [0.0, -ratio * st],
        ]
    )
    return n, jac
