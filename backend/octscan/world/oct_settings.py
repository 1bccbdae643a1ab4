"""Settings of the synthetic OCT B-scan: image layout, tissue, noise, artefacts (Section VI-B).

:class:`BScanSettings` holds everything that shapes a B-scan and is validated on construction
(ValueError, also under ``python -O``). Its properties give the image layout of Section VI-B
(Fig. 5 (d)): the polar image has ``depth_samples`` rows and ``a_lines`` columns; row r is at
the display radius r_in + r * depth_pixel_mm from the probe axis, row 0 on the inner wall of
the sheath; the first h_s rows are the sheath, the next h_m rows the distal marker sleeve (where
it covers the A-line), then the perception range of ``range_mm`` outside the sheath (Section
II-A). Radii are in mm from the probe axis in the imaging plane, angles in rad (A-line angle
phi about n from the x column of R_c0_oct), levels in dB relative to the sheath's outer
reflection (0 dB, displayed white).

Also what the B-scan modules share: :func:`check` (validation), :func:`wrap_angle` and the
array types ``Float32Array`` and ``UInt8Array`` (the polar image's dtype).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from octscan.types import FloatArray
from octscan.world.oct_tissue import MUCOSA_LAYERS, TissueLayer

Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]

TWO_PI = 2.0 * math.pi


def check(ok: bool, message: str) -> None:
    """Raise ValueError(message) unless ok (validation must survive ``python -O``)."""
    if not ok:
        raise ValueError(message)


def check_finite(name: str, value: float) -> None:
    """Raise ValueError unless value is a finite int or float (not a bool)."""
    check(
        isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value),
        f"{name}: must be a finite number, got {value!r}",
    )


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Angles wrapped to (-pi, pi]."""
    return np.asarray(np.pi - np.mod(np.pi - angle, TWO_PI))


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
            check(
                isinstance(v, int | np.integer) and not isinstance(v, bool),
                f"{name}: must be an integer, got {v!r}",
            )
        check(self.a_lines >= 8, f"a_lines: must be >= 8, got {self.a_lines}")
        check(self.depth_samples >= 16, f"depth_samples: must be >= 16, got {self.depth_samples}")
        check(self.streak_count >= 0, "streak_count: must be >= 0")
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
            check_finite(name, getattr(self, name))
        check(self.sheath_inner_radius_mm > 0, "sheath_inner_radius_mm: must be > 0")
        check(
            self.sheath_outer_radius_mm > self.sheath_inner_radius_mm,
            "sheath_outer_radius_mm: must be > sheath_inner_radius_mm",
        )
        check(self.marker_thickness_mm >= 0, "marker_thickness_mm: must be >= 0")
        check(0 <= self.marker_arc_rad <= TWO_PI, "marker_arc_rad: must be in [0, 2 pi]")
        check(self.range_mm > 0, "range_mm: must be > 0")
        check(self.surface_reflectivity >= 0, "surface_reflectivity: must be >= 0")
        check(self.compression_depth_mm > 0, "compression_depth_mm: must be > 0")
        check(self.axial_resolution_mm > 0, "axial_resolution_mm: must be > 0")
        check(self.marker_attenuation_per_mm >= 0, "marker_attenuation_per_mm: must be >= 0")
        for name in ("speckle_contrast", "interface_speckle_contrast"):
            check(0 <= getattr(self, name) <= 1, f"{name}: must be in [0, 1]")
        check(self.speckle_corr_rows >= 0, "speckle_corr_rows: must be >= 0")
        check(self.speckle_corr_alines >= 0, "speckle_corr_alines: must be >= 0")
        check(self.noise_sigma >= 0, "noise_sigma: must be >= 0")
        check(
            self.display_ceiling_db > self.display_floor_db,
            "display_ceiling_db: must be above display_floor_db",
        )
        check(0 <= self.nurd_amplitude_rad <= 0.3, "nurd_amplitude_rad: must be in [0, 0.3]")
        if self.ghost_depth_mm is not None:
            check_finite("ghost_depth_mm", self.ghost_depth_mm)
            check(
                0 <= self.ghost_depth_mm <= self.display_depth_mm,
                f"ghost_depth_mm: must be within the image [0, {self.display_depth_mm:.3f}] mm",
            )
        check(
            isinstance(self.layers, tuple) and len(self.layers) > 0,
            "layers: must be a non-empty tuple of TissueLayer",
        )
        for i, layer in enumerate(self.layers):
            check(isinstance(layer, TissueLayer), f"layers[{i}]: must be a TissueLayer")
            last = i == len(self.layers) - 1
            t = layer.thickness_mm
            check(
                (t == math.inf) if last else (isinstance(t, float | int) and 0 < t < math.inf),
                f"layers[{i}].thickness_mm: must be "
                + ("inf (the deepest layer)" if last else "finite and > 0"),
            )
            check_finite(f"layers[{i}].backscatter_db", layer.backscatter_db)
            check_finite(f"layers[{i}].attenuation_per_mm", layer.attenuation_per_mm)
            check(layer.attenuation_per_mm >= 0, f"layers[{i}].attenuation_per_mm: must be >= 0")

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
        off = np.abs(wrap_angle(np.asarray(phi_rad) - self.marker_center_rad))
        return np.asarray(off <= 0.5 * self.marker_arc_rad)


__all__ = [
    "TWO_PI",
    "BScanSettings",
    "Float32Array",
    "UInt8Array",
    "check",
    "check_finite",
    "wrap_angle",
]
