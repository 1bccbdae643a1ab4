"""The tissue of the synthetic OCT B-scan, in the imaging plane (Sections II-A and VI-B).

What it computes: the tissue's layers (:class:`TissueLayer`, :data:`MUCOSA_LAYERS`) and, for one
B-scan, where every A-line meets the (deformed) tissue surface (:func:`surface_hits`): the
physical radius of the hit, the incidence of the beam on the surface and how much the layers
below are compressed there.

Frame and units. Everything lives in the imaging plane (through the lens, orthogonal to the
probe direction n), in mm and rad. Radii rho are physical, measured from the probe axis (the
image's display radius adds the marker sleeve's thickness, :mod:`octscan.twin.oct_bscan`).
Angles dphi are A-line angles measured from phi_0, the direction of the closest tissue point.
The undeformed tissue is the line z = d at distance d = d_OCT from the axis (d < 0 when the
axis is under the surface); the contact profile uses xi across the line and z from the axis
towards the tissue.

Compliant contact. When the probe presses in (penetration p = r_out - d_OCT > 0, r_out the
outer sheath radius) the probe is not moved: the tissue wraps the sheath over a contact arc and
blends back to the plane with the outside profile of a Hertz contact, matched with a continuous
slope (:func:`contact_profile`); the layers below are pushed down and compressed with it. The
A-lines of the contact arc hit at rho = r_out, the sheath's outer wall, which the image draws on
row h_s + h_m (h_s where the marker sleeve does not cover the A-line) as Section VI-B requires.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray

_NEWTON_STEPS = 8


@dataclass(frozen=True)
class TissueLayer:
    """One layer of the tissue, parallel to its surface (thickness along the tissue normal m)."""

    name: str
    thickness_mm: float
    """Thickness along m before compression [mm]; ``math.inf`` for the last (deepest) layer."""
    backscatter_db: float
    """Backscattered intensity relative to the sheath's outer reflection (0 dB) [dB]."""
    attenuation_per_mm: float
    """Total attenuation coefficient mu_t [1/mm]; the signal falls as exp(-2 mu_t path)."""


MUCOSA_LAYERS: tuple[TissueLayer, ...] = (
    TissueLayer("epithelium", 0.10, -9.0, 1.5),
    TissueLayer("lamina propria", 0.15, -12.0, 2.5),
    TissueLayer("muscularis mucosae", 0.10, -21.0, 3.0),
    TissueLayer("submucosa", 0.45, -14.0, 2.0),
    TissueLayer("muscularis propria", math.inf, -22.0, 2.5),
)
"""Oesophageal mucosa as endoscopic OCT shows it: a bright epithelium and lamina propria, the thin
dark muscularis mucosae, the brighter submucosa, the dark muscularis propria (thicknesses and
coefficients of the usual order); the attenuation makes the image darker with depth overall."""


# --------------------------------------------------------------------------------------------
# Compliant contact: the deformed surface in the imaging plane.


def _hertz_outside(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """g(s) and g'(s): outside displacement of a Hertz contact, normalized so that g(1) = 1.

    For a sphere pressed into an elastic half-space the surface outside the contact radius a is
    pushed down by (delta / pi a^2) [(2a^2 - r^2) asin(a/r) + a sqrt(r^2 - a^2)] (Johnson, Contact
    Mechanics, 3.42); with s = r / a >= 1 this is delta/2 * g(s), g(1) = 1, g'(1) = -2, g ~ 1/s.
    Far out the closed form cancels, so a series in 1/s takes over.
    """
    s = np.maximum(s, 1.0)
    x = 1.0 / s
    far = s > 10.0
    with np.errstate(invalid="ignore"):
        root = np.sqrt(np.maximum(s * s - 1.0, 0.0))
        asn = np.arcsin(np.minimum(x, 1.0))
        g_near = (2.0 / np.pi) * ((2.0 - s * s) * asn + root)
        dg_near = (2.0 / np.pi) * (-2.0 * s * asn + 2.0 * root / s)
    x2 = x * x
    g_far = (2.0 / np.pi) * x * (4.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * 3.0 / 70.0))
    dg_far = -(2.0 / np.pi) * x2 * (4.0 / 3.0 + x2 * (2.0 / 5.0))
    return np.where(far, g_far, g_near), np.where(far, dg_far, dg_near)


@dataclass(frozen=True)
class ContactProfile:
    """Deformed surface z_s(xi) in the imaging plane, z along the tissue direction phi_0.

    Coordinates: xi across (along the undeformed tissue line), z from the probe axis towards the
    tissue. Undeformed surface z = d; the sheath's lower half z = sqrt(r^2 - xi^2).
    """

    d: float
    r: float
    a: float
    """Half-width of the contact (|xi| <= a: the tissue wraps the sheath)."""
    c: float
    """sqrt(r^2 - a^2): depth of the contact edge."""

    @property
    def w_edge(self) -> float:
        """Displacement of the surface at the contact edge."""
        return self.c - self.d

    def surface(self, xi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """z_s(xi) and dz_s/dxi."""
        axi = np.abs(xi)
        inside = axi <= self.a
        g, dg = _hertz_outside(axi / self.a)
        z_out = self.d + self.w_edge * g
        dz_out = self.w_edge * dg / self.a * np.sign(xi)
        z_in = np.sqrt(np.maximum(self.r * self.r - xi * xi, 0.0))
        dz_in = -xi / np.maximum(z_in, 1e-12)
        return np.where(inside, z_in, z_out), np.where(inside, dz_in, dz_out)


def contact_profile(d_mm: float, r_mm: float) -> ContactProfile:
    """The Hertz-like profile of a compliant tissue pressed by the sheath (d < r).

    Inside the contact the tissue follows the sheath; outside it is pushed down by
    w(xi) = w_a g(|xi| / a) (:func:`_hertz_outside`), w_a = c - d its value at the edge. Requiring
    the slope to be continuous at the edge, 2 w_a / a = a / c, gives 3c^2 - 2dc - r^2 = 0, so
    c = (d + sqrt(d^2 + 3 r^2)) / 3 and a = sqrt(r^2 - c^2): for a small penetration p = r - d,
    a^2 ~ r p as in Hertz's a^2 = R delta, and the contact widens with p (up to
    a = r sqrt(2/3) at d = 0, towards r as the axis goes deeper). No free parameter.
    """
    c = (d_mm + math.sqrt(d_mm * d_mm + 3.0 * r_mm * r_mm)) / 3.0
    a = math.sqrt(max(r_mm * r_mm - c * c, 1e-18))
    return ContactProfile(d=d_mm, r=r_mm, a=a, c=c)


@dataclass(frozen=True)
class SurfaceHits:
    """Where each A-line meets the tissue surface."""

    rho_mm: FloatArray
    """Physical radius of the hit (NaN: none within range)."""
    cos_incidence: FloatArray
    """|cos| of the angle between the beam and the surface normal at the hit."""
    compression: FloatArray
    """epsilon in [0, 1): the layers there are squeezed by 1 - epsilon."""
    contact_half_angle_rad: float


def surface_hits(
    dphi: FloatArray, d_mm: float, r_mm: float, compression_depth_mm: float, rho_max_mm: float
) -> SurfaceHits:
    """Intersect every A-line (angle dphi from phi_0) with the (deformed) tissue surface.

    Args:
        dphi: A-line angles from phi_0, wrapped to (-pi, pi] [rad].
        d_mm: d_OCT, distance from the probe axis to the undeformed tissue line [mm], finite.
        r_mm: outer sheath radius r_out, where the tissue touches the probe [mm].
        compression_depth_mm: depth over which the tissue takes up an indentation w: the layers
            are squeezed by the factor 1 - w / (w + compression_depth_mm) [mm].
        rho_max_mm: farthest radius that still counts as a hit [mm] (NaN beyond).
    """
    r = r_mm
    cos_p, sin_p = np.cos(dphi), np.sin(dphi)
    n = dphi.shape[0]
    nan = np.full(n, np.nan)
    if d_mm >= r:
        # No penetration: the straight line z = d, at radius d / cos(dphi).
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(cos_p > 1e-12, d_mm / cos_p, np.nan)
        rho = np.where(rho <= rho_max_mm, rho, np.nan)
        cos_inc = np.abs(cos_p)
        return SurfaceHits(rho, cos_inc, np.zeros(n), 0.0)

    prof = contact_profile(d_mm, r)
    half = math.asin(min(prof.a / r, 1.0))
    in_arc = (np.abs(dphi) <= half) & (cos_p > 0)
    rho = np.where(in_arc, r, nan)
    # Outside the arc f(rho) = rho cos - z_s(rho sin) is concave in rho (z_s is convex there) and
    # negative at rho = r; Newton from a point left of the first root climbs to it without
    # overshooting. Rays towards the tissue start at max(r, d / cos); rays away from it meet
    # tissue only when the axis is under the surface (d < 0): a coarse scan finds their bracket.
    todo = ~in_arc
    start = np.where(cos_p > 1e-12, np.maximum(r, d_mm / np.maximum(cos_p, 1e-12)), np.nan)
    if d_mm < 0:
        grid = np.linspace(r, rho_max_mm, 96)
        back = todo & ~(cos_p > 1e-12)
        if np.any(back):
            gb = grid[:, None]
            z, _ = prof.surface(gb * sin_p[None, back])
            f = gb * cos_p[None, back] - z
            pos = f >= 0
            found = pos.any(axis=0)
            first = np.argmax(pos, axis=0)
            left = grid[np.maximum(first - 1, 0)]
            sb = np.where(found, left, np.nan)
            start[back] = sb
    cand = todo & np.isfinite(start)
    x = start[cand]
    cc, ss = cos_p[cand], sin_p[cand]
    for _ in range(_NEWTON_STEPS):
        z, dz = prof.surface(x * ss)
        f = x * cc - z
        df = cc - dz * ss
        step = np.where(df > 1e-9, -f / np.maximum(df, 1e-9), 0.0)
        x = np.minimum(x + np.maximum(step, 0.0), 2.0 * rho_max_mm)
    z, _ = prof.surface(x * ss)
    ok = (np.abs(x * cc - z) < 1e-6) & (x <= rho_max_mm)
    rho[cand] = np.where(ok, x, np.nan)

    xi = np.where(np.isfinite(rho), rho, r) * sin_p
    z_s, dz_s = prof.surface(xi)
    w = np.maximum(z_s - d_mm, 0.0)
    eps = w / (w + compression_depth_mm)
    cos_inc = np.abs(sin_p * dz_s - cos_p) / np.sqrt(1.0 + dz_s * dz_s)
    return SurfaceHits(rho, cos_inc, eps, half)


__all__ = [
    "MUCOSA_LAYERS",
    "ContactProfile",
    "SurfaceHits",
    "TissueLayer",
    "contact_profile",
    "surface_hits",
]
