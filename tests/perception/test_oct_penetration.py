"""Penetration from the contact arc of a radial B-scan: the fault reaction's measurement.

Claims: zero arc, zero penetration; the model's inverse is exact on the model; on the twin's
compliant tissue the estimate grows with the true penetration and never reads low; the default
limit retracts before the sheath is half its radius in.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.config import ServiceConfig
from octscan.control.contact_state import ContactState
from octscan.perception.oct_contact import ContactDetectorSettings, detect_contact
from octscan.perception.oct_penetration import (
    contact_arc_rad,
    penetration_from_arc_mm,
    penetration_mm,
)
from octscan.twin.oct_bscan import BScanSettings, synthesize_bscan
from octscan.world.scene import TissuePlane

S = BScanSettings()
R_MM = S.sheath_outer_radius_mm
DETECTOR = ContactDetectorSettings.from_layout(
    S.sheath_inner_radius_mm, S.depth_pixel_mm, S.sheath_outer_radius_mm, S.marker_mm
)


def _bscan(penetration: float, tilt_rad: float, seed: int):  # type: ignore[no-untyped-def]
    """The twin's B-scan with the axis pressed ``penetration`` mm into a plane (normal -y)."""
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    m = np.array([0.0, -1.0, 0.0])
    h = (R_MM - penetration) * math.sqrt(1.0 - float(R[:, 2] @ m) ** 2)
    plane = TissuePlane(m=m, point_mm=-h * m)
    return synthesize_bscan(np.zeros(3), R, plane, S, np.random.default_rng(seed))


def test_no_arc_is_no_penetration_and_the_axis_at_the_surface_is_the_whole_radius() -> None:
    assert penetration_from_arc_mm(0.0, R_MM) == 0.0
    assert penetration_from_arc_mm(2 * math.acos(1 / math.sqrt(3)), R_MM) == pytest.approx(R_MM)
    assert penetration_from_arc_mm(2 * math.pi, R_MM) == R_MM
    with pytest.raises(ValueError, match="sheath_radius_mm"):
        penetration_from_arc_mm(1.0, 0.0)


@pytest.mark.parametrize("p_mm", [0.01, 0.05, 0.1, 0.2, 0.3, 0.45])
def test_the_model_inverse_returns_the_penetration_that_made_the_arc(p_mm: float) -> None:
    # The wrap: c solves 3c^2 - 2dc - r^2 = 0, the half-arc theta has cos(theta) = c / r.
    d = R_MM - p_mm
    c = (d + math.sqrt(d * d + 3 * R_MM * R_MM)) / 3
    arc = 2 * math.acos(c / R_MM)
    assert penetration_from_arc_mm(arc, R_MM) == pytest.approx(p_mm, abs=1e-12)


def test_outside_contact_the_arc_and_the_estimate_are_zero() -> None:
    near = detect_contact(_bscan(-0.6, 0.05, 0).polar, DETECTOR)
    assert near.state is ContactState.NEAR
    assert contact_arc_rad(near) == 0.0 and penetration_mm(near, R_MM) == 0.0


def test_on_the_twins_tissue_the_estimate_grows_with_the_penetration_and_never_reads_low() -> None:
    truths = [0.02, 0.05, 0.1, 0.15, 0.2, 0.3]  # touching at 0 is the detector's boundary
    for tilt, seed in [(0.0, 1), (0.1, 2), (0.05, 3)]:
        estimates = []
        for p in truths:
            b = _bscan(p, tilt, seed)
            det = detect_contact(b.polar, DETECTOR)
            assert det.state is ContactState.CONTACT
            assert contact_arc_rad(det) >= b.contact_arc_rad  # touching A-lines all counted
            estimates.append(penetration_mm(det, R_MM))
        assert all(e >= p for e, p in zip(estimates, truths, strict=True)), estimates
        assert all(b > a for a, b in zip(estimates, estimates[1:], strict=False)), estimates
        assert max(e - p for e, p in zip(estimates, truths, strict=True)) < 0.2


def test_the_default_limit_retracts_before_the_sheath_is_half_its_radius_in() -> None:
    limit = ServiceConfig().penetration_limit_mm
    first_over = next(
        p for p in np.arange(0.0, R_MM, 0.02)
        if penetration_mm(detect_contact(_bscan(float(p), 0.05, 4).polar, DETECTOR), R_MM) > limit
    )  # fmt: skip
    assert 0.1 <= first_over <= 0.5 * R_MM, first_over
