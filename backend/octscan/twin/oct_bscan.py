"""Synthetic radial OCT B-scan of the digital twin (Sections II and VI-B, Fig. 5 (d)).

This is the public entry point of the B-scan twin; the pieces live in
:mod:`~octscan.world.oct_settings` (:class:`BScanSettings`, the image layout),
:mod:`~octscan.world.oct_tissue` (layers, compliant contact, where the A-lines hit the tissue),
:mod:`~octscan.world.oct_display` (:func:`polar_to_cartesian`) and
:mod:`~octscan.twin.oct_sample_poses` (:func:`sample_poses`), and their public names are
re-exported here. This module synthesizes the image (:func:`synthesize_bscan`, :class:`BScan`)
from tables that depend on the settings only, and writes PNG samples and a benchmark of it.

Geometry (Sections II-A, III-B). The probe's lens is at ``t_c0_oct`` in F_c0 [mm]; its body
frame R_c0_oct has columns x, y, z = n (the probe direction). The side-looking beam turns in the
imaging plane (through the lens, orthogonal to n): A-line k leaves the probe axis in the
direction u_k = cos(phi_k) x + sin(phi_k) y, phi_k = 2 pi k / a_lines (+ NURD jitter when that
artefact is on). One turn is one B-scan (50 Hz). The tissue is the plane of
:class:`~octscan.world.scene.TissuePlane` (unit m out of the tissue). The imaging plane cuts it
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

Tissue (compliant, :mod:`~octscan.world.oct_tissue`). The surface gives a bright interface,
then layers (mucosa by default) with their own backscatter and Beer-Lambert attenuation (round
trip, along the beam), fully developed speckle (multiplicative, exponential intensity,
correlated over ~1 px in both axes), additive noise (the noise floor, itself speckle-like) and
log compression to uint8, as OCT systems display it. When the probe presses in (penetration
p = r_out - d_OCT > 0) the tissue wraps the sheath with a Hertz-like profile and the layers
below are pushed down and compressed with it.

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

import numpy as np
import numpy.typing as npt
from scipy.special import erf

from octscan.control.contact_state import ContactState
from octscan.twin.oct_sample_poses import SamplePose, sample_poses
from octscan.types import FloatArray
from octscan.world.contact_model import contact_state
from octscan.world.oct_display import polar_to_cartesian
from octscan.world.oct_settings import (
    TWO_PI,
    BScanSettings,
    Float32Array,
    UInt8Array,
    check,
    wrap_angle,
)
from octscan.world.oct_tissue import MUCOSA_LAYERS, SurfaceHits, TissueLayer, surface_hits
from octscan.world.scene import TissuePlane

PARALLEL_SIN_BELOW = 1e-6
"""|sin(n, m)| below which the imaging plane runs parallel to the tissue (as ``oct_gap_mm``)."""
UNIT_TOLERANCE = 1e-6
"""Allowed deviation of |n|, |m| and R^T R from 1 and I."""
_LOG_ZERO = -80.0
"""log of "no signal" in the layer template: exp(-80) ~ 2e-35, far below any noise floor."""
_BANKS = 2
"""Independent fields per bank; with the random row/column offsets and flips a frame picks one of
~10^6 distinct windows."""


@dataclass(frozen=True)
class BScan:
    """One synthetic radial B-scan and its ground truth."""

    polar: UInt8Array
    """(depth_samples, a_lines) uint8: row 0 the inner sheath wall, column k A-line k."""
    d_oct_mm: float
    """Distance from the probe axis to the (undeformed) tissue line in the imaging plane [mm];
    inf when the imaging plane runs parallel to the tissue; negative when the axis is under it."""
    gap_mm: float
    """d_oct - r_out [mm]: agrees with ``octscan.world.contact_model.oct_gap_mm``."""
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
    check(t.shape == (3,), f"t_c0_oct_mm: must have shape (3,), got {t.shape}")
    check(R.shape == (3, 3), f"R_c0_oct: must have shape (3, 3), got {R.shape}")
    check(bool(np.all(np.isfinite(t))), "t_c0_oct_mm: must be finite")
    check(bool(np.all(np.isfinite(R))), "R_c0_oct: must be finite")
    n_norm = float(np.linalg.norm(R[:, 2]))
    check(
        abs(n_norm - 1.0) <= UNIT_TOLERANCE,
        f"R_c0_oct: its z column (probe direction n) must be a unit vector, |n| = {n_norm:.9g}",
    )
    check(
        float(np.max(np.abs(R.T @ R - np.eye(3)))) <= UNIT_TOLERANCE
        and float(np.linalg.det(R)) > 0,
        "R_c0_oct: must be a rotation (orthonormal columns x, y, n, right-handed)",
    )
    m = np.asarray(plane.m, dtype=float)
    p0 = np.asarray(plane.point_mm, dtype=float)
    check(m.shape == (3,) and p0.shape == (3,), "plane: m and point_mm must have shape (3,)")
    check(bool(np.all(np.isfinite(m)) and np.all(np.isfinite(p0))), "plane: must be finite")
    m_norm = float(np.linalg.norm(m))
    check(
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
    check(isinstance(s, BScanSettings), "settings: must be a BScanSettings")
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
    hits: SurfaceHits | None = None
    # Beyond range_mm outside the sheath the probe sees nothing (Section II-A): tissue is drawn
    # exactly when the label says it is in view (gap <= range_mm); A-lines whose surface lies
    # up to half a row beyond the last row still show it there.
    rho_max = r_out + s.range_mm + 0.5 * px
    if not parallel and gap <= s.range_mm:
        hits = surface_hits(wrap_angle(phi - phi0), d_oct, r_out, s.compression_depth_mm, rho_max)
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
    hits: SurfaceHits,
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


# --------------------------------------------------------------------------------------------
# PNG samples and the benchmark.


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
    check(isinstance(n, int) and n > 0, "n: must be a positive integer")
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
    # Re-exported from octscan.world.oct_settings, octscan.world.oct_tissue,
    # octscan.world.oct_display and octscan.twin.oct_sample_poses.
    "BScanSettings",
    "MUCOSA_LAYERS",
    "TissueLayer",
    "polar_to_cartesian",
    "SamplePose",
    "sample_poses",
    # This module's own.
    "BScan",
    "synthesize_bscan",
    "benchmark_bscan",
    "write_samples",
]
