"""How far the sheath presses into the tissue, from the contact arc of a radial B-scan.

The contact state (Section VI-B, :mod:`~octscan.perception.oct_contact`) says only *that* the
tissue touches the sheath: in state III the surface sits at the sheath's outer wall, whatever
the force. But a compliant tissue pressed by a cylinder wraps it over an arc that widens with
the penetration, and a radial B-scan sees that arc directly: the A-lines whose surface lies on the
sheath's wall. This module turns that arc into a penetration, so that the service can retract a
probe that presses too hard (a fault reaction, not part of the paper's controller).

Model. A cylinder of radius r whose axis lies at d < r from the undeformed tissue surface; the
tissue follows the sheath over |xi| <= a and joins the undeformed plane with the outside profile
of a Hertz contact, the slope continuous at the edge: then c = sqrt(r^2 - a^2), the depth of the
contact edge below the axis, solves 3 c^2 - 2 d c - r^2 = 0 (the twin's
:func:`octscan.world.oct_tissue.contact_profile`; for a small penetration p = r - d it gives
Hertz's a^2 ~ r p). Seen from the axis, the arc's half-angle theta has cos(theta) = c / r, so

    d = (3 c^2 - r^2) / (2 c),   p = r - d,   c = r cos(theta).

A-lines within a row of the wall count as touching, so the arc, and the penetration, are read on
the high side: a reaction on it errs towards retracting early.
"""

from __future__ import annotations

import math

import numpy as np

from octscan.control.contact_state import ContactState
from octscan.perception.oct_contact import ContactDetection

TOUCH_TOLERANCE_ROWS = 1.0
"""An A-line whose first tissue row is within this of the nearest one counts as touching."""


def contact_arc_rad(
    detection: ContactDetection, tolerance_rows: float = TOUCH_TOLERANCE_ROWS
) -> float:
    """The angle over which the tissue touches the sheath [rad]; 0 unless in CONTACT."""
    if detection.state is not ContactState.CONTACT:
        return 0.0
    rows = np.asarray(detection.surface_row_px, dtype=float)
    if rows.size == 0 or not np.any(np.isfinite(rows)):
        return 0.0
    nearest = float(np.nanmin(rows))
    touching = int(np.count_nonzero(rows <= nearest + tolerance_rows))
    return 2.0 * math.pi * touching / rows.size


def penetration_from_arc_mm(arc_rad: float, sheath_radius_mm: float) -> float:
    """Penetration p [mm] of a sheath of radius r whose contact arc is ``arc_rad`` (module doc).

    Arcs beyond the model's range (the axis at or below the surface: theta >= arccos(1/sqrt(3)))
    give at least r: as deep as the model can tell.
    """
    if not sheath_radius_mm > 0:
        raise ValueError(f"sheath_radius_mm must be > 0, got {sheath_radius_mm}")
    theta = min(max(arc_rad / 2.0, 0.0), math.pi / 2)
    r = sheath_radius_mm
    c = r * math.cos(theta)
    if c <= r / math.sqrt(3.0):
        return r
    d = (3.0 * c * c - r * r) / (2.0 * c)
    return max(0.0, r - d)


def penetration_mm(detection: ContactDetection, sheath_radius_mm: float) -> float:
    """The penetration read from one B-scan's contact detection [mm] (0 unless in CONTACT)."""
    return penetration_from_arc_mm(contact_arc_rad(detection), sheath_radius_mm)
