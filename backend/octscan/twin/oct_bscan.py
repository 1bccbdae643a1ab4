"""Synthetic radial OCT B-scan of the digital twin (Sections II and VI-B, Fig. 5 (d)).

Geometry (Sections II-A, III-B). The probe's lens is at ``t_c0_oct`` in F_c0 [mm]; its body
frame R_c0_oct has columns x, y, z = n (the probe direction). The side-looking beam turns in the
imaging plane (through the lens, orthogonal to n): A-line k leaves the probe axis in the
direction u_k = cos(phi_k) x + sin(phi_k) y, phi_k = 2 pi k / a_lines (+ NURD jitter when that
artefact is on). One turn is one B-scan (50 Hz). The tissue is the plane of
:class:`~octscan.sim.scene.TissuePlane` (unit m out of the tissue). The imaging plane cuts it
along a line at d_OCT = h / sqrt(1 - (n.m)^2) from the axis (h = height of the lens above the
plane); A-line k meets that line at radius d_OCT / cos(phi_k - phi_0), phi_0 the direction of
the tissue in the imaging plane.

Image layout (Section VI-B, Fig. 5 (d)). ``polar`` has depth_samples rows and a_lines columns;
row r is at the *display* radius r_in + r * depth_pixel_mm, row 0 on the inner wall of the
sheath. The first h_s rows are the sheath, the next h_m rows the distal camera marker (a sleeve
on the probe at the lens, Section VI-A; the beam crosses it), then the 3.5 mm perception range
outside the sheath (Section II-A). A tissue point at physical radius rho >= r_out (outer sheath
radius, the controller's ``robot.sheath_radius_mm``) is drawn at row
h_s + h_m(phi) + (rho - r_out) / depth_pixel_mm, with h_m(phi) = h_m where the sleeve covers the
A-line and 0 elsewhere: the sleeve adds its (optical) thickness to the path of the light, while
the radius at which the tissue touches the probe stays r_out. So the paper's rule holds exactly:
the surface starts at row h_s + h_m (h_i = h_s + h_m) iff the gap d_OCT - r_out is <= 0.

Tissue (compliant). The surface gives a bright interface, then layers (mucosa by default:
epithelium, lamina propria, muscularis mucosae, submucosa, muscularis propria) with their own
backscatter and Beer-Lambert attenuation (round trip, along the beam), fully developed speckle
(multiplicative, exponential intensity, correlated over ~1 px in both axes), additive noise (the
noise floor, itself speckle-like) and log compression to uint8, as OCT systems display it. When
the probe presses in (penetration p = r_out - d_OCT > 0) the probe is not moved: the tissue
wraps the sheath over a contact arc and blends back to the plane with the outside profile of a
Hertz contact, matched with a continuous slope (see :func:`_contact_profile`); the layers below
are pushed down and compressed with it.

Speed. Everything that depends on the settings only (sheath and marker bands, layer templates,
speckle and noise banks) is computed once per :class:`BScanSettings` and cached; a frame picks
random offsets into the banks, solves the geometry per A-line (a_lines values) and fills the
image with a few vectorized float32 passes (~1-2 ms at 512 x 256, see :func:`benchmark_bscan`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
from scipy.special import erf

from octscan.control.contact_state import ContactState
from octscan.sim.contact_model import contact_state
from octscan.sim.scene import TissuePlane
from octscan.types import FloatArray

Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]

TWO_PI = 2.0 * math.pi
PARALLEL_SIN_BELOW = 1e-6
"""|sin(n, m)| below which the imaging plane runs parallel to the tissue (as ``oct_gap_mm``)."""
UNIT_TOLERANCE = 1e-6
"""Allowed deviation of |n|, |m| and R^T R from 1 and I."""
_LOG_ZERO = -80.0
"""log of "no signal" in the layer template: exp(-80) ~ 2e-35, far below any noise floor."""
_NEWTON_STEPS = 8
_BANKS = 2
"""Independent fields per bank; with the random row/column offsets and flips a frame picks one of
~10^6 distinct windows."""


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


def _check(ok: bool, message: str) -> None:
    """Raise ValueError(message) unless ok (validation must survive ``python -O``)."""
    if not ok:
        raise ValueError(message)


def _finite(name: str, value: float) -> None:
    _check(
        isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value),
        f"{name}: must be a finite number, got {value!r}",
    )


@dataclass(frozen=True)
class BScanSettings:
    """Everything that shapes a synthetic B-scan; validated on construction (ValueError).

    Radii are measured from the probe axis in the imaging plane. Levels in dB are relative to the
    sheath's outer reflection (0 dB, displayed white). Artefacts are off by default.
    """

    a_lines: int = 512
    """A-lines per B-scan (one turn of the beam), >= 8."""
    depth_samples: int = 256
    """Rows of the polar image, >= 16."""
    sheath_inner_radius_mm: float = 0.35
    """Inner wall of the sheath: row 0."""
    sheath_outer_radius_mm: float = 0.5
    """Outer wall of the sheath, where the tissue touches (config ``robot.sheath_radius_mm``)."""
    marker_thickness_mm: float = 0.08
    """Thickness of the distal marker sleeve crossed by the beam; 0 for no marker."""
    marker_arc_rad: float = TWO_PI
    """Angular extent of the sleeve around the probe (2 pi: a full ring; 0: no marker)."""
    marker_center_rad: float = 0.0
    """Centre of the sleeve's arc, as an A-line angle (about n from x of R_c0_oct)."""
    range_mm: float = 3.5
    """Perception range outside the sheath (Section II-A), the last row."""
    layers: tuple[TissueLayer, ...] = MUCOSA_LAYERS
    """Tissue layers from the surface down; the last one must be infinitely thick."""
    surface_reflectivity: float = 0.35
    """Linear intensity of the tissue's surface reflection at normal incidence (0: none)."""
    tissue_gain_db: float = 0.0
    """Added to every layer's backscatter (negative: a weaker tissue)."""
    layer_boundary_db: float = -24.0
    """Level of the thin reflections at the boundaries between layers [dB]."""
    compression_depth_mm: float = 1.5
    """Depth over which the tissue takes up an indentation: a surface pushed down by w squeezes
    the layers by the factor 1 - w / (w + compression_depth_mm)."""
    axial_resolution_mm: float = 0.02
    """FWHM of the axial point-spread function (interfaces are this thick)."""
    sheath_level_db: float = -4.0
    """Scattering of the sheath's material between its two wall reflections."""
    marker_level_db: float = -4.0
    """Scattering of the marker sleeve."""
    marker_attenuation_per_mm: float = 3.0
    """Attenuation in the sleeve; the tissue seen through it is dimmed by exp(-2 mu t)."""
    speckle_contrast: float = 1.0
    """std / mean of the speckle of scattering media (1: fully developed)."""
    interface_speckle_contrast: float = 0.4
    """Speckle contrast of the specular reflections (sheath walls, tissue surface, ghost)."""
    speckle_corr_rows: float = 0.8
    """Correlation length of the speckle along the A-line [rows] (Gaussian sigma of the field)."""
    speckle_corr_alines: float = 1.2
    """Correlation length of the speckle across A-lines [A-lines]."""
    noise_floor_db: float = -41.0
    """Mean level of the detection noise (speckle-like, exponential intensity) [dB]."""
    noise_sigma: float = 2.0
    """Standard deviation of an extra Gaussian noise on the displayed grey levels [0-255 units]."""
    display_floor_db: float = -48.0
    """Level displayed as grey 0."""
    display_ceiling_db: float = 0.0
    """Level displayed as grey 255."""
    ghost_depth_mm: float | None = None
    """Artefact: a ghost line from internal reflections at this display depth below row 0 [mm]."""
    ghost_level_db: float = -20.0
    streak_count: int = 0
    """Artefact: this many random bright A-lines per frame (glints, lost synchronization)."""
    streak_level_db: float = -6.0
    nurd_amplitude_rad: float = 0.0
    """Artefact: non-uniform rotation distortion, a smooth random jitter of the A-line angles of
    about this amplitude (<= 0.3 rad so the angles stay increasing)."""
    bank_seed: int = 0
    """Seed of the precomputed speckle and noise banks (per-frame randomness comes from rng)."""

    def __post_init__(self) -> None:
        for name in ("a_lines", "depth_samples", "streak_count", "bank_seed"):
            v = getattr(self, name)
            _check(
                isinstance(v, int | np.integer) and not isinstance(v, bool),
                f"{name}: must be an integer, got {v!r}",
            )
        _check(self.a_lines >= 8, f"a_lines: must be >= 8, got {self.a_lines}")
        _check(self.depth_samples >= 16, f"depth_samples: must be >= 16, got {self.depth_samples}")
        _check(self.streak_count >= 0, "streak_count: must be >= 0")
        for name in (
            "sheath_inner_radius_mm",
            "sheath_outer_radius_mm",
            "marker_thickness_mm",
            "marker_arc_rad",
            "marker_center_rad",
            "range_mm",
            "surface_reflectivity",
            "tissue_gain_db",
            "layer_boundary_db",
            "compression_depth_mm",
            "axial_resolution_mm",
            "sheath_level_db",
            "marker_level_db",
            "marker_attenuation_per_mm",
            "speckle_contrast",
            "interface_speckle_contrast",
            "speckle_corr_rows",
            "speckle_corr_alines",
            "noise_floor_db",
            "noise_sigma",
            "display_floor_db",
            "display_ceiling_db",
            "ghost_level_db",
            "streak_level_db",
            "nurd_amplitude_rad",
        ):
            _finite(name, getattr(self, name))
        _check(self.sheath_inner_radius_mm > 0, "sheath_inner_radius_mm: must be > 0")
        _check(
            self.sheath_outer_radius_mm > self.sheath_inner_radius_mm,
            "sheath_outer_radius_mm: must be > sheath_inner_radius_mm",
        )
        _check(self.marker_thickness_mm >= 0, "marker_thickness_mm: must be >= 0")
        _check(0 <= self.marker_arc_rad <= TWO_PI, "marker_arc_rad: must be in [0, 2 pi]")
        _check(self.range_mm > 0, "range_mm: must be > 0")
        _check(self.surface_reflectivity >= 0, "surface_reflectivity: must be >= 0")
        _check(self.compression_depth_mm > 0, "compression_depth_mm: must be > 0")
        _check(self.axial_resolution_mm > 0, "axial_resolution_mm: must be > 0")
        _check(self.marker_attenuation_per_mm >= 0, "marker_attenuation_per_mm: must be >= 0")
        for name in ("speckle_contrast", "interface_speckle_contrast"):
            _check(0 <= getattr(self, name) <= 1, f"{name}: must be in [0, 1]")
        _check(self.speckle_corr_rows >= 0, "speckle_corr_rows: must be >= 0")
        _check(self.speckle_corr_alines >= 0, "speckle_corr_alines: must be >= 0")
        _check(self.noise_sigma >= 0, "noise_sigma: must be >= 0")
        _check(
            self.display_ceiling_db > self.display_floor_db,
            "display_ceiling_db: must be above display_floor_db",
        )
        _check(0 <= self.nurd_amplitude_rad <= 0.3, "nurd_amplitude_rad: must be in [0, 0.3]")
        if self.ghost_depth_mm is not None:
            _finite("ghost_depth_mm", self.ghost_depth_mm)
            _check(
                0 <= self.ghost_depth_mm <= self.display_depth_mm,
                f"ghost_depth_mm: must be within the image [0, {self.display_depth_mm:.3f}] mm",
            )
        _check(
            isinstance(self.layers, tuple) and len(self.layers) > 0,
            "layers: must be a non-empty tuple of TissueLayer",
        )
        for i, layer in enumerate(self.layers):
            _check(isinstance(layer, TissueLayer), f"layers[{i}]: must be a TissueLayer")
            last = i == len(self.layers) - 1
            t = layer.thickness_mm
            _check(
                (t == math.inf) if last else (isinstance(t, float | int) and 0 < t < math.inf),
                f"layers[{i}].thickness_mm: must be "
                + ("inf (the deepest layer)" if last else "finite and > 0"),
            )
            _finite(f"layers[{i}].backscatter_db", layer.backscatter_db)
            _finite(f"layers[{i}].attenuation_per_mm", layer.attenuation_per_mm)
            _check(layer.attenuation_per_mm >= 0, f"layers[{i}].attenuation_per_mm: must be >= 0")

    @property
    def has_marker(self) -> bool:
        """Whether the beam crosses a marker sleeve anywhere (thickness and arc > 0)."""
        return self.marker_thickness_mm > 0 and self.marker_arc_rad > 0

    @property
    def marker_mm(self) -> float:
        """Marker thickness in the image [mm] (0 without a marker)."""
        return self.marker_thickness_mm if self.has_marker else 0.0

    @property
    def display_depth_mm(self) -> float:
        """Display radius span of the image, row 0 to the last row: sheath + marker + range."""
        return (
            self.sheath_outer_radius_mm
            - self.sheath_inner_radius_mm
            + self.marker_mm
            + self.range_mm
        )

    @property
    def depth_pixel_mm(self) -> float:
        """Radial size of one row [mm]; the last row is at range_mm outside the sheath (+marker)."""
        return self.display_depth_mm / (self.depth_samples - 1)

    @property
    def h_s_px(self) -> float:
        """h_s of Section VI-B: the sheath's thickness in rows (its outer wall is at this row)."""
        return (self.sheath_outer_radius_mm - self.sheath_inner_radius_mm) / self.depth_pixel_mm

    @property
    def h_m_px(self) -> float:
        """h_m of Section VI-B: the marker's thickness in rows (0 without a marker)."""
        return self.marker_mm / self.depth_pixel_mm

    def marker_covers(self, phi_rad: FloatArray) -> npt.NDArray[np.bool_]:
        """Whether the sleeve covers the A-lines at angles phi (any shape, [rad])."""
        if not self.has_marker:
            return np.zeros(np.shape(phi_rad), dtype=bool)
        if self.marker_arc_rad >= TWO_PI:
            return np.ones(np.shape(phi_rad), dtype=bool)
        off = np.abs(_wrap(np.asarray(phi_rad) - self.marker_center_rad))
        return np.asarray(off <= 0.5 * self.marker_arc_rad)


@dataclass(frozen=True)
class BScan:
    """One synthetic radial B-scan and its ground truth."""

    polar: UInt8Array
    """(depth_samples, a_lines) uint8: row 0 the inner sheath wall, column k A-line k."""
    d_oct_mm: float
    """Distance from the probe axis to the (undeformed) tissue line in the imaging plane [mm];
    inf when the imaging plane runs parallel to the tissue; negative when the axis is under it."""
    gap_mm: float
    """d_oct - r_out [mm]: agrees with ``octscan.sim.contact_model.oct_gap_mm``."""
    penetration_mm: float
    """max(0, r_out - d_oct) [mm]: how far the probe presses into the compliant tissue."""
    surface_row: FloatArray
    """(a_lines,) row of the (deformed) tissue surface per A-line, NaN where out of range."""
    contact_state: ContactState
    """III CONTACT (gap <= 0), II NEAR (0 < gap <= range_mm), I NO_OBJECT (Section VI-B)."""
    contact_arc_rad: float
    """Angle over which the tissue wraps the sheath (0 without penetration)."""
    a_line_angle_rad: FloatArray
    """(a_lines,) true beam angle of each column [rad] (differs from 2 pi k / N with NURD)."""
    tissue_direction_rad: float
    """phi_0: angle of the closest tissue point in the imaging plane; NaN if parallel."""


def _wrap(angle: FloatArray) -> FloatArray:
    """Angles wrapped to (-pi, pi]."""
    return np.asarray(np.pi - np.mod(np.pi - angle, TWO_PI))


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
class _ContactProfile:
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


def _contact_profile(d_mm: float, r_mm: float) -> _ContactProfile:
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
    return _ContactProfile(d=d_mm, r=r_mm, a=a, c=c)


@dataclass(frozen=True)
class _Hits:
    """Where each A-line meets the tissue surface."""

    rho_mm: FloatArray
    """Physical radius of the hit (NaN: none within range)."""
    cos_incidence: FloatArray
    """|cos| of the angle between the beam and the surface normal at the hit."""
    compression: FloatArray
    """epsilon in [0, 1): the layers there are squeezed by 1 - epsilon."""
    contact_half_angle_rad: float


def _surface_hits(
    dphi: FloatArray, d_mm: float, settings: BScanSettings, rho_max_mm: float
) -> _Hits:
    """Intersect every A-line (angle dphi from phi_0) with the (deformed) tissue surface."""
    r = settings.sheath_outer_radius_mm
    cos_p, sin_p = np.cos(dphi), np.sin(dphi)
    n = dphi.shape[0]
    nan = np.full(n, np.nan)
    if d_mm >= r:
        # No penetration: the straight line z = d, at radius d / cos(dphi).
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(cos_p > 1e-12, d_mm / cos_p, np.nan)
        rho = np.where(rho <= rho_max_mm, rho, np.nan)
        cos_inc = np.abs(cos_p)
        return _Hits(rho, cos_inc, np.zeros(n), 0.0)

    prof = _contact_profile(d_mm, r)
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
    eps = w / (w + settings.compression_depth_mm)
    cos_inc = np.abs(sin_p * dz_s - cos_p) / np.sqrt(1.0 + dz_s * dz_s)
    return _Hits(rho, cos_inc, eps, half)


# --------------------------------------------------------------------------------------------
# What depends on the settings only, computed once.


@dataclass(frozen=True)
class _Tables:
    x_static: Float32Array
    """(2, depth, a_lines): speckled weight of the sheath (+ marker in [1]) per pixel."""
    y_static: Float32Array
    """(2, depth, a_lines): unspeckled part of the same."""
    marker_transmission: float
    """Round-trip intensity transmission of the sleeve."""
    log_template: Float32Array
    """log backscatter vs. normal depth below the surface (index 0: no tissue)."""
    atten_template: Float32Array
    """One-way integral of mu_t over normal depth, same sampling."""
    template_step_mm: float
    sigma_rows: float
    """Gaussian sigma of the axial PSF [rows]."""
    streak_profile: Float32Array
    """(depth,) linear intensity of a streak A-line."""
    speckle_bank: Float32Array
    """(_BANKS, 2 depth, 2 a_lines) exponential intensity, mean 1, circular in both axes."""
    noise_bank: Float32Array
    gauss_bank: Float32Array | None
    grey_scale: float
    grey_offset: float


def _db(level_db: float) -> float:
    return float(10.0 ** (level_db / 10.0))


def _speckle_bank(
    rng: np.random.Generator, rows: int, cols: int, sigma_r: float, sigma_c: float
) -> Float32Array:
    """Correlated fully developed speckle: |filtered complex Gaussian|^2, mean 1.

    The field is filtered by a Gaussian (sigma in px) in the Fourier domain, so it is circular in
    both axes; columns are stored twice so that any window of a_lines columns is a plain slice.
    """
    field_c = rng.standard_normal((_BANKS, rows, cols)) + 1j * rng.standard_normal(
        (_BANKS, rows, cols)
    )
    fr = np.fft.fftfreq(rows)[:, None]
    fc = np.fft.fftfreq(cols)[None, :]
    kernel = np.exp(-2.0 * np.pi**2 * ((sigma_r * fr) ** 2 + (sigma_c * fc) ** 2))
    filtered = np.fft.ifft2(np.fft.fft2(field_c, axes=(1, 2)) * kernel, axes=(1, 2))
    intensity = np.abs(filtered) ** 2
    intensity /= intensity.mean(axis=(1, 2), keepdims=True)
    return np.ascontiguousarray(np.concatenate([intensity, intensity], axis=2), dtype=np.float32)


def _box(x: FloatArray, lo: float, hi: float, sigma: float) -> FloatArray:
    """Indicator of [lo, hi] blurred by a Gaussian PSF of std sigma."""
    k = 1.0 / (math.sqrt(2.0) * sigma)
    return np.asarray(0.5 * (erf((x - lo) * k) - erf((x - hi) * k)))


def _gauss(x: FloatArray, mu: float, sigma: float) -> FloatArray:
    return np.asarray(np.exp(-0.5 * ((x - mu) / sigma) ** 2))


@functools.lru_cache(maxsize=8)
def _tables(settings: BScanSettings) -> _Tables:
    s = settings
    depth, n_al = s.depth_samples, s.a_lines
    px = s.depth_pixel_mm
    sigma_mm = max(s.axial_resolution_mm / 2.3548, 0.5 * px)
    r_in, r_out, t_m = s.sheath_inner_radius_mm, s.sheath_outer_radius_mm, s.marker_mm
    rho: FloatArray = np.asarray(r_in + px * np.arange(depth), dtype=np.float64)  # display radius

    # The bands are cut sharply at their outer edge (the PSF's tail is not drawn beyond it): rows
    # from ceil(h_s + h_m) on hold only tissue and noise, so a detector that discards the first
    # h_s + h_m rows (Section VI-B) never sees the bands. Each band's outer reflection is centred
    # half a row inside its edge, so that it is the band's brightest row, its last one.
    half_row = 0.5 * px
    # Sheath: reflections at both walls and the polymer between them; a homogeneous material,
    # so it takes the low speckle contrast of the specular reflections.
    sheath = (
        _gauss(rho, r_in, sigma_mm)
        + _gauss(rho, r_out - half_row, sigma_mm)
        + _db(s.sheath_level_db) * _box(rho, r_in, r_out, sigma_mm)
    ) * (rho <= r_out + 1e-9)
    # Marker: a scattering, attenuating sleeve just outside the sheath, and its outer surface.
    marker_diff = np.zeros(depth)
    marker_spec = np.zeros(depth)
    if t_m > 0:
        inside = np.clip(rho - r_out, 0.0, t_m)
        cut = rho <= r_out + t_m + 1e-9
        marker_diff = (
            _db(s.marker_level_db)
            * _box(rho, r_out, r_out + t_m, sigma_mm)
            * np.exp(-2.0 * s.marker_attenuation_per_mm * inside)
            * cut
        )
        marker_spec = 0.7 * _gauss(rho, r_out + t_m - half_row, sigma_mm) * cut
    ghost = (
        _db(s.ghost_level_db) * _gauss(rho, r_in + s.ghost_depth_mm, sigma_mm)
        if s.ghost_depth_mm is not None
        else np.zeros(depth)
    )
    c, ci = s.speckle_contrast, s.interface_speckle_contrast
    x_static = np.empty((2, depth, n_al), dtype=np.float32)
    y_static = np.empty((2, depth, n_al), dtype=np.float32)
    # [0]: A-lines outside the marker's arc (sheath only); [1]: through the marker.
    for k, (diff, spec) in enumerate(
        ((np.zeros(depth), sheath + ghost), (marker_diff, sheath + ghost + marker_spec))
    ):
        x_static[k] = (c * diff + ci * spec)[:, None]
        y_static[k] = ((1.0 - c) * diff + (1.0 - ci) * spec)[:, None]

    # Layers as a function of the (uncompressed) depth D below the surface along the normal.
    # Index j >= 1 samples D = (j - 1) step; index 0 is "above the surface" (no tissue). The body
    # starts sharply at the surface: the surface reflection's PSF-wide line covers the edge, and
    # a blur in D would leak above the surface by sigma / cos(incidence) at grazing A-lines.
    step = 0.25 * px
    n_t = int(math.ceil(2.0 * s.display_depth_mm / step)) + 2
    depth_d: FloatArray = np.asarray(step * (np.arange(n_t) - 1.0), dtype=np.float64)
    tops = np.concatenate([[0.0], np.cumsum([lay.thickness_mm for lay in s.layers[:-1]])])
    idx = np.clip(np.searchsorted(tops, depth_d, side="right") - 1, 0, len(s.layers) - 1)
    back = np.array([_db(lay.backscatter_db + s.tissue_gain_db) for lay in s.layers])
    mu = np.array([lay.attenuation_per_mm for lay in s.layers])
    signal: FloatArray = np.asarray(back[idx], dtype=np.float64)
    for top in tops[1:]:
        signal += _db(s.layer_boundary_db + s.tissue_gain_db) * _gauss(depth_d, top, sigma_mm)
    mu_cum = np.concatenate([[0.0], np.cumsum(mu[:-1] * np.diff(tops))])
    atten = mu_cum[idx] + mu[idx] * (np.maximum(depth_d, 0.0) - tops[idx])
    log_t = np.log(np.maximum(signal, 1e-300))
    log_t = np.maximum(log_t, _LOG_ZERO)
    log_t[0] = _LOG_ZERO

    streak = _db(s.streak_level_db) * np.exp(-(rho - r_in) / 1.5)

    bank_rng = np.random.default_rng(s.bank_seed)
    speckle = _speckle_bank(bank_rng, 2 * depth, n_al, s.speckle_corr_rows, s.speckle_corr_alines)
    noise = _speckle_bank(bank_rng, 2 * depth, n_al, s.speckle_corr_rows, s.speckle_corr_alines)
    gauss = None
    if s.noise_sigma > 0:
        g = bank_rng.standard_normal((_BANKS, 2 * depth, n_al)) * s.noise_sigma
        gauss = np.ascontiguousarray(np.concatenate([g, g], axis=2), dtype=np.float32)
    span = s.display_ceiling_db - s.display_floor_db
    return _Tables(
        x_static=x_static,
        y_static=y_static,
        marker_transmission=math.exp(-2.0 * s.marker_attenuation_per_mm * t_m),
        log_template=log_t.astype(np.float32),
        atten_template=atten.astype(np.float32),
        template_step_mm=step,
        sigma_rows=sigma_mm / px,
        streak_profile=streak.astype(np.float32),
        speckle_bank=speckle,
        noise_bank=noise,
        gauss_bank=gauss,
        grey_scale=255.0 * 10.0 / span,
        grey_offset=-255.0 * s.display_floor_db / span + 0.5,
    )


def _bank_window(
    bank: Float32Array, rng: np.random.Generator, depth: int, n_al: int
) -> Float32Array:
    """A random (depth, n_al) window of a bank: field, row offset, column roll, flips."""
    b = int(rng.integers(bank.shape[0]))
    r0 = int(rng.integers(bank.shape[1] - depth + 1))
    c0 = int(rng.integers(n_al))
    w = bank[b, r0 : r0 + depth, c0 : c0 + n_al]
    flip = int(rng.integers(4))
    if flip & 1:
        w = w[::-1]
    if flip & 2:
        w = w[:, ::-1]
    return w


# --------------------------------------------------------------------------------------------
# Public API.


def _validate_pose(t: FloatArray, R: FloatArray, plane: TissuePlane) -> tuple[FloatArray, ...]:
    t = np.asarray(t, dtype=float)
    R = np.asarray(R, dtype=float)
    _check(t.shape == (3,), f"t_c0_oct_mm: must have shape (3,), got {t.shape}")
    _check(R.shape == (3, 3), f"R_c0_oct: must have shape (3, 3), got {R.shape}")
    _check(bool(np.all(np.isfinite(t))), "t_c0_oct_mm: must be finite")
    _check(bool(np.all(np.isfinite(R))), "R_c0_oct: must be finite")
    n_norm = float(np.linalg.norm(R[:, 2]))
    _check(
        abs(n_norm - 1.0) <= UNIT_TOLERANCE,
        f"R_c0_oct: its z column (probe direction n) must be a unit vector, |n| = {n_norm:.9g}",
    )
    _check(
        float(np.max(np.abs(R.T @ R - np.eye(3)))) <= UNIT_TOLERANCE
        and float(np.linalg.det(R)) > 0,
        "R_c0_oct: must be a rotation (orthonormal columns x, y, n, right-handed)",
    )
    m = np.asarray(plane.m, dtype=float)
    p0 = np.asarray(plane.point_mm, dtype=float)
    _check(m.shape == (3,) and p0.shape == (3,), "plane: m and point_mm must have shape (3,)")
    _check(bool(np.all(np.isfinite(m)) and np.all(np.isfinite(p0))), "plane: must be finite")
    m_norm = float(np.linalg.norm(m))
    _check(
        abs(m_norm - 1.0) <= UNIT_TOLERANCE,
        f"plane.m: must be a unit vector, |m| = {m_norm:.9g}",
    )
    return t, R, m, p0


def _nurd(rng: np.random.Generator, theta: FloatArray, amplitude: float) -> FloatArray:
    """A smooth, periodic, random jitter of the beam angle (non-uniform rotation distortion)."""
    jitter = np.zeros_like(theta)
    for j in (1, 2, 3):
        jitter += rng.uniform(0.5, 1.0) / j * np.sin(j * theta + rng.uniform(0.0, TWO_PI))
    # sum of the 1/j weights <= 1.83: scale so the peak is ~amplitude and d(jitter)/dtheta < 1.
    return np.asarray(jitter * (amplitude / 1.83))


def synthesize_bscan(
    t_c0_oct_mm: FloatArray,
    R_c0_oct: FloatArray,
    plane: TissuePlane,
    settings: BScanSettings | None = None,
    rng: np.random.Generator | None = None,
) -> BScan:
    """Render the radial B-scan the probe would acquire, and its ground truth.

    Args:
        t_c0_oct_mm: lens position in F_c0 [mm], (3,).
        R_c0_oct: probe body frame in F_c0 (3, 3), columns x, y, z = n (e.g.
            ``RobotModel.frame_ck(q_ins, lens_sigma_mm)``: F_ck only translates from F_c0).
        plane: the tissue (F_c0), m unit and pointing out of the tissue.
        settings: image, tissue, noise and artefact parameters (default :class:`BScanSettings`).
        rng: per-frame randomness (speckle window, noise, artefacts); same seed, same image.

    Raises:
        ValueError: wrong shapes, non-finite values, a non-unit n or m, R not a rotation.
    """
    s = settings if settings is not None else BScanSettings()
    _check(isinstance(s, BScanSettings), "settings: must be a BScanSettings")
    gen = rng if rng is not None else np.random.default_rng()
    t, R, m, p0 = _validate_pose(t_c0_oct_mm, R_c0_oct, plane)
    tab = _tables(s)
    depth, n_al = s.depth_samples, s.a_lines
    px = s.depth_pixel_mm
    r_out = s.sheath_outer_radius_mm

    # Geometry of the imaging plane against the tissue (Fig. 2), as oct_gap_mm computes it.
    h = float(m @ (t - p0))
    cos_nm = float(R[:, 2] @ m)
    sin_nm = math.sqrt(max(0.0, 1.0 - cos_nm * cos_nm))
    parallel = sin_nm < PARALLEL_SIN_BELOW
    d_oct = math.inf if parallel else h / sin_nm
    gap = d_oct - r_out
    penetration = max(0.0, r_out - d_oct)
    phi0 = math.nan if parallel else math.atan2(-float(m @ R[:, 1]), -float(m @ R[:, 0]))

    theta = TWO_PI * np.arange(n_al) / n_al
    phi = theta + _nurd(gen, theta, s.nurd_amplitude_rad) if s.nurd_amplitude_rad > 0 else theta
    covered = s.marker_covers(phi)
    marker_rows = np.where(covered, s.h_m_px, 0.0)

    surface_row = np.full(n_al, np.nan)
    arc = 0.0
    hits: _Hits | None = None
    # Beyond range_mm outside the sheath the probe sees nothing (Section II-A); half a row of
    # slack so that the tissue at exactly range_mm is still drawn on the last row.
    rho_max = r_out + s.range_mm + 0.5 * px
    if not parallel and gap <= s.range_mm + 0.5 * px:
        hits = _surface_hits(_wrap(phi - phi0), d_oct, s, rho_max)
        surface_row = s.h_s_px + marker_rows + (hits.rho_mm - r_out) / px
        arc = 2.0 * hits.contact_half_angle_rad

    which = 1 if s.has_marker else 0
    if s.has_marker and not covered.all():
        x = np.where(covered[None, :], tab.x_static[1], tab.x_static[0])
        y = np.where(covered[None, :], tab.y_static[1], tab.y_static[0])
    else:
        x = tab.x_static[which].copy()
        y = tab.y_static[which].copy()

    finite = np.isfinite(surface_row)
    if hits is not None and finite.any():
        _add_tissue(x, y, s, tab, surface_row, finite, covered, hits)
    if s.streak_count > 0:
        cols = gen.integers(0, n_al, size=s.streak_count)
        x[:, cols] += s.interface_speckle_contrast * tab.streak_profile[:, None]
        y[:, cols] += (1.0 - s.interface_speckle_contrast) * tab.streak_profile[:, None]

    speckle = _bank_window(tab.speckle_bank, gen, depth, n_al)
    noise = _bank_window(tab.noise_bank, gen, depth, n_al)
    img = x
    img *= speckle
    img += y
    img += np.float32(_db(s.noise_floor_db)) * noise
    # Log compression: grey = 255 (10 log10 I - floor) / (ceiling - floor).
    np.log10(img, out=img)
    img *= np.float32(tab.grey_scale)
    img += np.float32(tab.grey_offset)
    if tab.gauss_bank is not None:
        img += _bank_window(tab.gauss_bank, gen, depth, n_al)
    np.clip(img, 0.0, 255.0, out=img)
    polar = img.astype(np.uint8)

    return BScan(
        polar=polar,
        d_oct_mm=d_oct,
        gap_mm=gap,
        penetration_mm=penetration,
        surface_row=surface_row,
        contact_state=contact_state(gap, s.range_mm),
        contact_arc_rad=arc,
        a_line_angle_rad=phi,
        tissue_direction_rad=phi0,
    )


def _add_tissue(
    x: Float32Array,
    y: Float32Array,
    s: BScanSettings,
    tab: _Tables,
    surface_row: FloatArray,
    finite: npt.NDArray[np.bool_],
    covered: npt.NDArray[np.bool_],
    hits: _Hits,
) -> None:
    """Add the tissue's surface reflection and layers (linear intensity) into x and y in place."""
    depth = s.depth_samples
    px = s.depth_pixel_mm
    cos_inc = np.clip(hits.cos_incidence, 0.1, 1.0)
    through = np.where(covered, tab.marker_transmission, 1.0)
    row_s = np.where(finite, surface_row, 0.0)

    # Layers: a pixel delta rows below the surface is at the normal depth
    # D = delta px cos(incidence) / (1 - eps) of the uncompressed tissue; the round trip crosses
    # the layers' attenuation along the beam, 2 int(mu dD) / cos(incidence) (compression keeps
    # the attenuation of a layer: the same scatterers in less thickness).
    g = cos_inc / (1.0 - hits.compression)
    alpha = np.where(finite, px * g / tab.template_step_mm, 0.0)
    beta = np.where(finite, 1.0 - row_s * alpha, 0.0)  # index = 1 + D / step, floored
    r0 = int(max(0.0, math.floor(float(np.min(row_s[finite])))))
    rows = np.arange(r0, depth, dtype=np.float32)[:, None]
    fidx = rows * alpha.astype(np.float32)[None, :] + beta.astype(np.float32)[None, :]
    np.clip(fidx, 0.0, float(tab.log_template.shape[0] - 1), out=fidx)
    idx = fidx.astype(np.intp)
    expo = np.take(tab.atten_template, idx)
    expo *= (-2.0 / cos_inc).astype(np.float32)[None, :]
    expo += np.take(tab.log_template, idx)
    gain = np.where(finite, through, 1.0)
    expo += np.log(gain).astype(np.float32)[None, :]
    np.exp(expo, out=expo)
    c = np.float32(s.speckle_contrast)
    x[r0:] += c * expo
    y[r0:] += (np.float32(1.0) - c) * expo

    # Surface reflection: a PSF-wide line at the surface row, stronger near normal incidence.
    cols = np.flatnonzero(finite)
    if s.surface_reflectivity > 0 and cols.size:
        half = int(math.ceil(4.0 * tab.sigma_rows))
        offs = np.arange(-half, half + 2)
        base = np.floor(surface_row[cols]).astype(np.intp)
        rr = base[None, :] + offs[:, None]
        amp = s.surface_reflectivity * (0.2 + 0.8 * cos_inc[cols] ** 4) * through[cols]
        val = amp[None, :] * np.exp(
            -0.5 * ((rr - surface_row[cols][None, :]) / tab.sigma_rows) ** 2
        )
        ok = (rr >= 0) & (rr < depth)
        cc = np.broadcast_to(cols[None, :], rr.shape)
        ci = s.interface_speckle_contrast
        x[rr[ok], cc[ok]] += (ci * val[ok]).astype(np.float32)
        y[rr[ok], cc[ok]] += ((1.0 - ci) * val[ok]).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _cartesian_maps(settings: BScanSettings, size_px: int) -> tuple[Float32Array, Float32Array]:
    """cv2.remap maps: for each display pixel, its (column, row) in the padded polar image."""
    s = settings
    outer = s.sheath_inner_radius_mm + s.display_depth_mm
    mm_per_px = 2.0 * outer / size_px
    c = (size_px - 1) / 2.0
    v, u = np.mgrid[0:size_px, 0:size_px].astype(float)
    X, Y = (u - c) * mm_per_px, (v - c) * mm_per_px
    phi = np.mod(np.arctan2(Y, X), TWO_PI)
    rho = np.hypot(X, Y)
    map_x = (phi / TWO_PI * s.a_lines).astype(np.float32)
    map_y = ((rho - s.sheath_inner_radius_mm) / s.depth_pixel_mm).astype(np.float32)
    return map_x, map_y


def polar_to_cartesian(
    polar: UInt8Array, settings: BScanSettings, size_px: int = 512
) -> UInt8Array:
    """The radial B-scan as the probe sees it: a square image with the probe axis at the centre.

    Seen along n (from the proximal side): x of R_c0_oct to the right, y down, the A-line angle
    phi increasing clockwise on screen. The disc inside the sheath (radius < r_in) is black.
    Scale: the last row (range_mm outside the sheath) touches the image border.
    """
    _check(
        isinstance(polar, np.ndarray)
        and polar.dtype == np.uint8
        and polar.shape == (settings.depth_samples, settings.a_lines),
        f"polar: must be uint8 of shape ({settings.depth_samples}, {settings.a_lines})",
    )
    _check(isinstance(size_px, int) and size_px >= 16, "size_px: must be an integer >= 16")
    map_x, map_y = _cartesian_maps(settings, size_px)
    # One wrapped column so that interpolation between the last and the first A-line works.
    padded = np.concatenate([polar, polar[:, :1]], axis=1)
    out = cv2.remap(
        padded, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    return np.asarray(out, dtype=np.uint8)


# --------------------------------------------------------------------------------------------
# Sample poses, PNG samples and the benchmark.


@dataclass(frozen=True)
class SamplePose:
    """A probe pose from the default robot (q_initial) and a tissue placed at a chosen gap."""

    name: str
    t_c0_oct_mm: FloatArray
    R_c0_oct: FloatArray
    plane: TissuePlane
    gap_mm: float


def sample_poses(
    gaps_mm: tuple[tuple[str, float], ...] = (
        ("no_object", 5.0),
        ("near", 1.2),
        ("contact", -0.15),
    ),
    tilt: float = 0.12,
) -> list[SamplePose]:
    """Poses of the default config's probe at q_initial, one per (name, gap) of ``gaps_mm``.

    The scene's normal is made nearly orthogonal to n (the paper's goal m . n = 0; ``tilt`` is
    n . m) and the plane is shifted along it to each gap.
    """
    from octscan.config import load_config
    from octscan.sim.scenario import camera_from_config, model_from_config

    config = load_config(None, [])
    model = model_from_config(config, camera_from_config(config))
    q = np.array(config.robot.q_initial)
    probe = model.probe(q)
    R = model.frame_ck(q[:3], model.instrument.lens_sigma_mm)
    n = R[:, 2]
    m0 = np.array(config.scene.normal)
    m = m0 - (m0 @ n) * n
    m /= np.linalg.norm(m)
    m = m * math.sqrt(1.0 - tilt * tilt) + tilt * n
    m /= np.linalg.norm(m)
    sin_nm = math.sqrt(1.0 - float(n @ m) ** 2)
    poses = []
    for name, gap in gaps_mm:
        h = (config.robot.sheath_radius_mm + gap) * sin_nm
        plane = TissuePlane(m=m, point_mm=probe.t_c0_oct - h * m)
        poses.append(SamplePose(name, probe.t_c0_oct.copy(), R, plane, gap))
    return poses


def write_samples(
    out_dir: Path, settings: BScanSettings | None = None, seed: int = 0
) -> list[Path]:
    """Write docs-style PNGs of the three contact states: polar and Cartesian side by side.

    Files: twin_bscan_no_object.png, twin_bscan_near.png, twin_bscan_contact.png in ``out_dir``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = settings if settings is not None else BScanSettings()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for k, pose in enumerate(sample_poses()):
        scan = synthesize_bscan(
            pose.t_c0_oct_mm, pose.R_c0_oct, pose.plane, s, np.random.default_rng(seed + k)
        )
        cart = polar_to_cartesian(scan.polar, s, 512)
        fig, (ax_p, ax_c) = plt.subplots(
            1, 2, figsize=(11.5, 4.6), gridspec_kw={"width_ratios": [1.6, 1.0]}
        )
        depth_mm = s.display_depth_mm
        ax_p.imshow(
            scan.polar,
            cmap="gray",
            vmin=0,
            vmax=255,
            aspect="auto",
            extent=(0.0, 360.0, depth_mm, 0.0),
            interpolation="nearest",
        )
        # Ticks on the right edge mark the calibrated band rows (Section VI-B); the image itself
        # carries no overlay, so that it looks like what a detector gets.
        for row, label, dy in ((s.h_s_px, "h_s", -0.09), (s.h_s_px + s.h_m_px, "h_s + h_m", 0.09)):
            y = row * s.depth_pixel_mm
            ax_p.axhline(y, xmin=0.985, xmax=1.0, color="tab:orange", lw=1.2)
            ax_p.text(
                362, y + dy, label, color="tab:orange", fontsize=7, va="center", clip_on=False
            )
        ax_p.set_xlabel("A-line angle phi [deg]")
        ax_p.set_ylabel("depth from inner sheath wall [mm]")
        ax_p.set_title("polar B-scan (rows: depth, columns: A-lines)", fontsize=9)
        half = s.sheath_inner_radius_mm + depth_mm
        ax_c.imshow(cart, cmap="gray", vmin=0, vmax=255, extent=(-half, half, half, -half))
        ax_c.set_xlabel("x [mm]")
        ax_c.set_ylabel("y [mm]")
        ax_c.set_title("Cartesian (seen along n)", fontsize=9)
        gap_txt = "inf" if not math.isfinite(scan.gap_mm) else f"{scan.gap_mm:+.2f} mm"
        fig.suptitle(
            f"{pose.name}: state {scan.contact_state.name}, gap {gap_txt}, "
            f"penetration {scan.penetration_mm:.2f} mm, contact arc "
            f"{math.degrees(scan.contact_arc_rad):.0f} deg",
            fontsize=10,
        )
        fig.tight_layout()
        path = out_dir / f"twin_bscan_{pose.name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def benchmark_bscan(
    n: int = 300, settings: BScanSettings | None = None, seed: int = 0
) -> dict[str, float | int | dict[str, float]]:
    """Time synthesize_bscan over n frames per contact state (the cached tables are built first).

    Returns median_ms and p99_ms over all frames, n, and the same per state in ``by_state``.
    """
    _check(isinstance(n, int) and n > 0, "n: must be a positive integer")
    s = settings if settings is not None else BScanSettings()
    rng = np.random.default_rng(seed)
    poses = sample_poses()
    for pose in poses:  # build the tables, warm the caches
        for _ in range(3):
            synthesize_bscan(pose.t_c0_oct_mm, pose.R_c0_oct, pose.plane, s, rng)
    by_state: dict[str, float] = {}
    all_ms: list[float] = []
    for pose in poses:
        ms = []
        for _ in range(n):
            t0 = time.perf_counter()
            synthesize_bscan(pose.t_c0_oct_mm, pose.R_c0_oct, pose.plane, s, rng)
            ms.append((time.perf_counter() - t0) * 1e3)
        by_state[f"{pose.name}_median_ms"] = float(np.median(ms))
        by_state[f"{pose.name}_p99_ms"] = float(np.percentile(ms, 99))
        all_ms.extend(ms)
    return {
        "median_ms": float(np.median(all_ms)),
        "p99_ms": float(np.percentile(all_ms, 99)),
        "n": len(all_ms),
        "by_state": by_state,
    }


__all__ = [
    "MUCOSA_LAYERS",
    "BScan",
    "BScanSettings",
    "SamplePose",
    "TissueLayer",
    "benchmark_bscan",
    "polar_to_cartesian",
    "sample_poses",
    "synthesize_bscan",
    "write_samples",
]
