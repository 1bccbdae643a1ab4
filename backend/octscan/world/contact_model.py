"""Contact state from geometry: the distance, in the OCT imaging plane, from probe to tissue.

The imaging plane is orthogonal to the probe direction n at the lens t. It cuts the tissue plane
along a line; d_OCT (Fig. 2) is the distance from the probe axis to that line within the imaging
plane, h / sqrt(1 - (n.m)^2) for a lens at height h above the surface. The gap between the sheath
and the tissue is d_OCT - r_sheath. States (Section VI-B): III (contact) when the gap is <= 0,
II (near) when 0 < gap <= the perception depth, I (no object) beyond or when the imaging plane
runs parallel to the tissue.
"""

from __future__ import annotations

import math
from dataclasses import replace

from octscan.control.contact_state import ContactState
from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.robot import ProbeKinematics
from octscan.types import FloatArray
from octscan.world.scene import TissuePlane


def oct_gap_mm(
    t_c0: FloatArray, n: FloatArray, plane: TissuePlane, sheath_radius_mm: float
) -> float:
    """Signed gap between sheath and tissue in the imaging plane [mm]; inf if they never meet."""
    h = plane.signed_height_mm(t_c0)
    cos_nm = float(n @ plane.m)
    sin_nm = math.sqrt(max(0.0, 1.0 - cos_nm * cos_nm))
    if sin_nm < 1e-6:
        return math.inf
    return h / sin_nm - sheath_radius_mm


TOUCH_TOLERANCE_MM = 1e-6
"""A gap this small counts as touching (round-off of the rigid-tissue projection)."""


def contact_state(gap_mm: float, perception_depth_mm: float) -> ContactState:
    """Quantize the gap into the states I/II/III."""
    if gap_mm <= TOUCH_TOLERANCE_MM:
        return ContactState.CONTACT
    if gap_mm <= perception_depth_mm:
        return ContactState.NEAR
    return ContactState.NO_OBJECT


def rest_on_surface(
    probe: ProbeKinematics, plane: TissuePlane, sheath_radius_mm: float, camera: PinholeCamera
) -> tuple[ProbeKinematics, float]:
    """A rigid tissue: where the model would put the sheath into it, the instrument deflects.

    The lens is moved back along m until the sheath just touches the surface (gap = 0); its
    direction is kept. Returns the probe as it really is and the commanded penetration [mm]
    (how far the model's sheath went past the surface; 0 when it did not).
    """
    gap = oct_gap_mm(probe.t_c0_oct, probe.n, plane, sheath_radius_mm)
    if not gap < 0.0:
        return probe, 0.0
    cos_nm = float(probe.n @ plane.m)
    sin_nm = math.sqrt(max(0.0, 1.0 - cos_nm * cos_nm))
    lift = -gap * sin_nm  # the height change that brings the gap back to 0
    t_c0 = probe.t_c0_oct + lift * plane.m
    t_ck = probe.t_ck_oct + lift * plane.m
    moved = replace(
        probe,
        t_c0_oct=t_c0,
        t_ck_oct=t_ck,
        p_c0_px=camera.project(t_c0),
        s_ck_px=camera.project(t_ck),
    )
    return moved, -gap
