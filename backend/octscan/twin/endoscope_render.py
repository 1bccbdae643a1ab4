"""The endoscope camera of the digital twin: a fast renderer of tissue, board and instrument.

Frames (docs/glossary.md): the tissue plane, the board and the texture are fixed in F_c0; the
camera F_ck is F_c0 translated by ``camera_position_c0_mm`` (no rotation); the instrument rides
with the endoscope, so its geometry comes from the true ``RobotModel`` directly in F_ck. Pixels
follow :class:`~octscan.kinematics.camera.PinholeCamera`: pixel centres at integer (u, v).

A frame is drawn in four steps:

1. the tissue plane: the cached texture (:mod:`octscan.twin.tissue_texture`) warped by the
   plane's homography, times a cached shading map (a light at the camera gives
   cos(incidence) / distance^2, times the lens's vignetting), plus optional wet glints and the
   trough of a probe pressed into the tissue;
2. the instrument (shaft from the channel exit, constant-curvature bending section, straight
   probe, rounded tip) and the two coloured marker sleeves, as cylinders and spheres ray-cast
   per pixel inside their screen boxes by a numba kernel with a z-buffer (no painter's
   ordering needed; :mod:`octscan.twin.endoscope_raycast`); a hit is dropped when it lies
   before the near plane or below the undeformed tissue surface. A second kernel shades the
   winning pixels only, Blinn-Phong for the light guide beside the lens: dark rims, a
   highlight stripe along the tube;
3. an optional mucus blob over a marker, and the markers' visible fractions;
4. optics blur and sensor noise.

Everything that depends only on the camera intrinsics and the plane's normal (shading,
vignetting, specular lobe), the texture and the noise are cached; a 640 x 480 frame costs
about 5 ms on one core (``benchmark_render``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
from numba import njit

from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.robot import RobotModel
from octscan.twin.endoscope_raycast import (
    FAR_MM,
    LABEL_INSTRUMENT,
    LABEL_MARKER0,
    LABEL_MARKER1,
    LABEL_OCCLUDER,
    LABEL_PROBE,
    LABEL_TISSUE,
    centreline_ck,
    clip_boxes,
    instrument_primitives,
    marker_alone_px,
    raycast,
    screen_boxes,
)
from octscan.twin.tissue_texture import (
    GAMMA,
    LIGHT_BGR,
    REFERENCE_DISTANCE_MM,
    TextureSpec,
    add_wet_glints,
    noise_tile,
    paint_mucus_blob,
    shade_contact_trough,
    tissue_homography,
    tissue_maps,
    tissue_texture_bgrw,
)
from octscan.types import FloatArray
from octscan.world.scene import TissuePlane
from octscan.world.tissue_board import BoardSpec

if TYPE_CHECKING:
    from octscan.scan.scenario import Scenario

U8Array = npt.NDArray[np.uint8]

__all__ = [
    # Re-exported from octscan.twin.endoscope_raycast, where the ray casting lives.
    "LABEL_TISSUE", "LABEL_INSTRUMENT", "LABEL_PROBE", "LABEL_MARKER0", "LABEL_MARKER1",
    "LABEL_OCCLUDER", "centreline_ck", "instrument_primitives", "screen_boxes",
    # This module's own.
    "LIGHT_SOFTENING_MM", "LIGHTS_CK_MM", "MARKER_HSV_RANGES", "DEFAULT_MARKERS", "MarkerSpec",
    "TubeSpec", "EndoscopeScene", "RenderSettings", "RenderedFrame", "U8Array",
    "render_endoscope", "default_scene", "benchmark_render", "contact_q", "write_samples",
]  # fmt: skip

_NOISE_MARGIN_PX = 256
LIGHT_SOFTENING_MM = 15.0
"""Closer than about this, the instrument's irradiance stops growing as 1 / distance^2 (the
light guides' beams spread)."""
LIGHTS_CK_MM = np.array([[0.0, -4.5, 0.0]])
"""Exit of the light guide beside the lens, in F_ck [mm] (rows: several may share the light).
It shades the instrument, whose near parts are only a few times farther; for the tissue, 50 mm
and more away, the renderer puts it at the camera. One light: each costs ~20 ns a pixel."""
_ENCODE_LUT = np.round(255.0 * np.linspace(0.0, 1.0, 16385) ** GAMMA).astype(np.uint8)
"""DN of linear x, indexed by x * 16384 (steps < 1 DN above 5 DN): no pow per pixel."""


@dataclass(frozen=True)
class MarkerSpec:
    """A coloured sleeve around the instrument, centred on its axis (Section VI-A)."""

    centre_from_lens_mm: float
    """Arc length of the sleeve's centre from the lens [mm] (negative: proximal)."""
    length_mm: float
    radius_mm: float
    albedo_bgr: tuple[float, float, float]
    """Diffuse reflectance in 0..1 (B, G, R)."""


MARKER_HSV_RANGES = (((40, 110, 40), (85, 255, 255)), ((90, 110, 40), (130, 255, 255)))
"""OpenCV HSV (H in 0..180) ranges, low and high, that pick marker 0 (green) and marker 1
(blue) and nothing else of the twin's image: the tissue is red to pink (H < 12 or > 165), the
board and glints unsaturated."""

DEFAULT_MARKERS = (
    # Saturated green on the 0.5 mm probe at the lens: a 0.75 mm sleeve stands out of the sheath.
    MarkerSpec(0.0, 3.0, 0.75, (0.10, 0.72, 0.08)),
    # Saturated blue 25 mm proximal, i.e. at the tip of the bending section where the probe
    # leaves the 3.5 mm instrument: a sleeve on the probe would be half hidden inside the
    # instrument, so this one is a collar around the instrument's end.
    MarkerSpec(-25.0, 3.0, 1.9, (0.85, 0.32, 0.03)),
)


@dataclass(frozen=True)
class TubeSpec:
    """Radii of the instrument as the camera sees it [mm]."""

    instrument_radius_mm: float = 1.75
    """Shaft and bending section (3.5 mm diameter, Section II-A)."""
    probe_radius_mm: float = 0.5
    """OCT probe sheath (config ``robot.sheath_radius_mm``)."""
    tip_length_mm: float = 2.0
    """The probe goes on this far beyond the lens and ends in a hemisphere."""


def _finite_vector(name: str, value: object, size: int) -> FloatArray:
    arr = np.array(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class EndoscopeScene:
    """What the camera looks at, as it truly is (the twin's ground truth).

    ``camera`` holds the true intrinsics (they may differ from the calibrated ones the controller
    uses); ``model`` is the true robot; ``q_ins`` = [alpha_rad, beta_rad, d_mm] is the true
    instrument configuration; ``plane`` is in F_c0. ``penetration_mm`` is how far the compliant
    tissue is pressed in under the probe (the probe keeps its kinematic pose; the part below the
    undeformed surface is hidden by the geometry itself, and a trough is shaded around the
    contact). ``hidden_markers`` are covered by a mucus blob this frame.
    """

    camera: PinholeCamera
    camera_position_c0_mm: FloatArray
    model: RobotModel
    q_ins: FloatArray
    plane: TissuePlane
    penetration_mm: float = 0.0
    hidden_markers: tuple[int, ...] = ()
    board: BoardSpec = field(default_factory=BoardSpec)
    tube: TubeSpec = field(default_factory=TubeSpec)
    markers: tuple[MarkerSpec, ...] = DEFAULT_MARKERS

    def __post_init__(self) -> None:
        c = self.camera
        if not isinstance(c, PinholeCamera):
            raise ValueError("camera must be a PinholeCamera")
        intr = (c.fx_px, c.fy_px, c.cx_px, c.cy_px)
        if not all(math.isfinite(x) for x in intr) or c.fx_px <= 0 or c.fy_px <= 0:
            raise ValueError(f"camera intrinsics must be finite with fx, fy > 0, got {intr}")
        if not (16 <= c.width_px <= 4096 and 16 <= c.height_px <= 4096):
            raise ValueError(f"image size must be 16..4096 px, got {c.width_px}x{c.height_px}")
        set_ = object.__setattr__
        set_(self, "camera_position_c0_mm", _finite_vector(
            "camera_position_c0_mm", self.camera_position_c0_mm, 3))  # fmt: skip
        q = _finite_vector("q_ins", self.q_ins, 3)
        if q[2] < 0:
            raise ValueError(f"q_ins d_mm must be >= 0 (insertion beyond the channel), got {q[2]}")
        set_(self, "q_ins", q)
        m = _finite_vector("plane.m", self.plane.m, 3)
        if abs(float(np.linalg.norm(m)) - 1.0) > 1e-6:
            raise ValueError(f"plane.m must be a unit vector, got norm {np.linalg.norm(m)}")
        _finite_vector("plane.point_mm", self.plane.point_mm, 3)
        if self.plane.signed_height_mm(self.camera_position_c0_mm) <= 0:
            raise ValueError("the camera must be above the tissue (on the side m points to)")
        if not (math.isfinite(self.penetration_mm) and self.penetration_mm >= 0):
            raise ValueError(f"penetration_mm must be finite and >= 0, got {self.penetration_mm}")
        if len(self.markers) != 2:
            raise ValueError(f"exactly two markers are expected, got {len(self.markers)}")
        for k in self.hidden_markers:
            if k not in (0, 1):
                raise ValueError(f"hidden_markers holds marker indices 0 or 1, got {k}")
        t = self.tube
        if not (0 < t.probe_radius_mm <= t.instrument_radius_mm and t.tip_length_mm >= 0):
            raise ValueError(f"tube radii must satisfy 0 < probe <= instrument, got {t}")
        for mk in self.markers:
            if not (mk.length_mm > 0 and mk.radius_mm > 0) or not math.isfinite(
                mk.centre_from_lens_mm
            ):
                raise ValueError(f"marker length and radius must be positive, got {mk}")


@dataclass(frozen=True)
class RenderSettings:
    """Per-run options; the defaults give the clean default view (no glints, blob or noise)."""

    glints: bool = False
    """Wet specular highlights on the tissue (the specular spot, speckle, a few random ones)
    and a stronger specular stripe on the instrument."""
    random_glint_count: int = 3
    """Per-frame random small glints near the specular spot (drawn from ``rng``) with glints."""
    occluder_marker: int | None = None
    """Marker (0 or 1) partly covered by a mucus blob, or None."""
    occluded_fraction: float = 0.5
    """Requested covered fraction (the exact one is in ``marker_visible_fraction``)."""
    noise_sigma_dn: float = 0.0
    """Standard deviation of the additive sensor noise [DN of 255]."""
    optics_blur_sigma_px: float = 0.6
    exposure: float = 0.8
    vignetting_power: float = 2.0
    """Irradiance falls as cos^p of the field angle on top of the light's cos/d^2."""
    near_clip_mm: float = 1.0
    texture: TextureSpec = field(default_factory=TextureSpec)
    glint_seed: int = 1
    """Seed of the micro-facets of the tissue, which glint when they face the camera."""
    occluder_seed: int = 2

    def __post_init__(self) -> None:
        if self.occluder_marker is not None and self.occluder_marker not in (0, 1):
            raise ValueError(f"occluder_marker must be None, 0 or 1, got {self.occluder_marker}")
        if not (0.0 < self.occluded_fraction <= 1.0):
            raise ValueError(f"occluded_fraction must lie in (0, 1], got {self.occluded_fraction}")
        for name in ("noise_sigma_dn", "optics_blur_sigma_px", "vignetting_power"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 50.0):
                raise ValueError(f"{name} must be finite and in [0, 50], got {value}")
        if not (math.isfinite(self.exposure) and self.exposure > 0):
            raise ValueError(f"exposure must be positive, got {self.exposure}")
        if not (math.isfinite(self.near_clip_mm) and self.near_clip_mm > 0):
            raise ValueError(f"near_clip_mm must be positive, got {self.near_clip_mm}")
        if self.random_glint_count < 0:
            raise ValueError(f"random_glint_count must be >= 0, got {self.random_glint_count}")


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """An endoscope image and its ground truth, in the current camera F_ck."""

    image_bgr: U8Array
    """(H, W, 3) uint8."""
    labels: U8Array
    """(H, W) uint8: what each pixel shows (``LABEL_*``)."""
    marker_uv_px: FloatArray
    """(2, 2): row k = projection of marker k's centre on the axis (NaN behind the camera)."""
    marker_visible_fraction: FloatArray
    """(2,): pixels of marker k shown / pixels it would cover with only the tube it sits on (so
    occlusion by the tissue, other parts of the instrument and mucus counts; 0 out of view)."""
    lens_uv_px: FloatArray
    """(2,): projection of the lens."""
    marker_ck_mm: FloatArray
    """(2, 3): marker centres in F_ck."""


# ---------------------------------------------------------------------------- instrument shading


@njit(cache=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"}, nogil=True)
def _shade(img, labels, zbuf, normals, box, mats, cam, shade, lights, encode):
    """Colour the instrument pixels of ``box`` = [u0, u1, v0, v1) (in place), Blinn-Phong.

    shade = [light B, G, R, exposure * ref^2, knee, d0^2 (mm^2)]; lights (L, 3): exits of
    the light guides in F_ck [mm], sharing the light; mats[label] = [albedo B, G, R, ambient,
    k_specular, log2(shininess)]; encode: LUT from linear * (len - 1) to DN (GAMMA applied).
    """
    ifx, ify = 1.0 / cam[0], 1.0 / cam[1]
    knee, d0_sq = shade[4], shade[5]
    n_lut = encode.shape[0] - 1
    for v in range(box[2], box[3]):
        dy = (v - cam[3]) * ify
        for u in range(box[0], box[1]):
            lab = labels[v, u]
            if lab == 0:
                continue
            dx = (u - cam[2]) * ifx
            t = zbuf[v, u]
            nx, ny, nz = normals[v, u, 0], normals[v, u, 1], normals[v, u, 2]
            inv = 1.0 / math.sqrt(dx * dx + dy * dy + 1.0)
            vx, vy, vz = -dx * inv, -dy * inv, -inv  # towards the camera
            if nx * vx + ny * vy + nz * vz < 0.0:
                nx, ny, nz = -nx, -ny, -nz  # a cap seen from its inner side
            hx, hy, hz = t * dx, t * dy, t  # the hit point
            col_b = col_g = col_r = 0.0
            for j in range(lights.shape[0]):
                lx, ly, lz = lights[j, 0] - hx, lights[j, 1] - hy, lights[j, 2] - hz
                dist_sq = lx * lx + ly * ly + lz * lz
                il = 1.0 / math.sqrt(dist_sq)
                lx, ly, lz = lx * il, ly * il, lz * il
                cos_l = max(nx * lx + ny * ly + nz * lz, 0.0)
                bx, by, bz = lx + vx, ly + vy, lz + vz  # Blinn's half vector
                ib = 1.0 / math.sqrt(bx * bx + by * by + bz * bz + 1e-30)
                cos_h = max((nx * bx + ny * by + nz * bz) * ib, 1e-12)
                # 1 / distance^2, softened within d0 (the guides' beams spread).
                irr = shade[3] / (lights.shape[0] * (dist_sq + d0_sq))
                spec = cos_h
                for _ in range(int(mats[lab, 5])):  # cos_h^(2^k) by squaring: no pow
                    spec *= spec
                spec *= mats[lab, 4]
                diffuse = 0.9 * cos_l + mats[lab, 3]
                col_b += irr * (mats[lab, 0] * diffuse + spec)
                col_g += irr * (mats[lab, 1] * diffuse + spec)
                col_r += irr * (mats[lab, 2] * diffuse + spec)
            for ch in range(3):
                x = shade[ch] * (col_b if ch == 0 else col_g if ch == 1 else col_r)
                if x > knee:  # soft shoulder: near parts burn out gradually, like a sensor
                    x = knee + (1.0 - knee) * (1.0 - math.exp(-(x - knee) / (1.0 - knee)))
                img[v, u, ch] = encode[int(min(x, 1.0) * n_lut + 0.5)]


def _materials(scene: EndoscopeScene, glints: bool) -> FloatArray:
    """Rows by label: albedo B, G, R, ambient, k_specular, log2(shininess)."""
    boost = 2.5 if glints else 1.0
    mats = np.zeros((6, 6))
    mats[LABEL_INSTRUMENT] = [0.010, 0.010, 0.011, 0.10, 0.05 * boost, 4]  # black plastic
    mats[LABEL_PROBE] = [0.40, 0.42, 0.42, 0.10, 0.35 * boost, 6]  # light-grey sheath
    for k, mk in enumerate(scene.markers):
        mats[LABEL_MARKER0 + k] = [*mk.albedo_bgr, 0.12, 0.06, 5]  # matte: no boost
    return mats


# ----------------------------------------------------------------------------------- the frame


def render_endoscope(
    scene: EndoscopeScene, settings: RenderSettings, rng: np.random.Generator
) -> RenderedFrame:
    """Render the current camera's image and its ground truth (see the module doc).

    ``rng`` only drives per-frame randomness (sensor noise, random glints); the texture, the
    micro-facets and the blob shapes come from the seeds in ``settings``.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    cam = scene.camera
    w, h = cam.width_px, cam.height_px
    m = np.asarray(scene.plane.m, dtype=float)
    cam_pos = scene.camera_position_c0_mm
    height_mm = scene.plane.signed_height_mm(cam_pos)
    plane_row = np.array([m[0], m[1], m[2], float(m @ (scene.plane.point_mm - cam_pos))])
    # 1. Tissue: the texture warped into the image, times the cached shading.
    tex = tissue_texture_bgrw(settings.texture, scene.board)
    homography = tissue_homography(cam, scene.plane, cam_pos, settings.texture)
    warped = cv2.warpPerspective(
        tex, homography, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )
    shade, _, lobe_box = tissue_maps(cam, (m[0], m[1], m[2]), settings.vignetting_power)
    wet = np.array(warped[lobe_box[2] : lobe_box[3], lobe_box[0] : lobe_box[1], 3], np.uint8)
    gain = (settings.exposure / height_mm**2) ** GAMMA
    cv2.multiply(warped, shade, dst=warped, scale=gain, dtype=cv2.CV_8U)
    img: U8Array = np.asarray(cv2.cvtColor(warped, cv2.COLOR_BGRA2BGR), dtype=np.uint8)
    if settings.glints:
        add_wet_glints(img, wet, cam, scene.plane, cam_pos, settings.exposure,
                       settings.vignetting_power, settings.texture, settings.glint_seed,
                       settings.random_glint_count, rng)  # fmt: skip
    if scene.penetration_mm > 0:
        lens = scene.model.instrument.lens_sigma_mm
        sig = np.linspace(scene.model.instrument.bending_length_mm,
                          lens + scene.tube.tip_length_mm, 16)  # fmt: skip
        axis = np.array([centreline_ck(scene.model, scene.q_ins, float(x)) for x in sig])
        shade_contact_trough(img, cam, plane_row, axis, scene.tube.probe_radius_mm,
                             scene.penetration_mm, settings.near_clip_mm)  # fmt: skip
    # 2. Instrument and markers.
    near = settings.near_clip_mm
    prims, boxes = screen_boxes(instrument_primitives(scene, near), cam, near)
    labels = np.zeros((h, w), np.uint8)
    zbuf = np.full((h, w), FAR_MM, np.float32)
    normals = np.empty((h, w, 3), np.float32)  # only read where labels says a part was hit
    cam_row = np.array([cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px])
    in_image = clip_boxes(boxes, 0, w, 0, h)
    raycast(labels, zbuf, normals, prims, in_image, cam_row, plane_row, near,
             np.zeros(2, np.int64))  # fmt: skip
    if len(prims):
        union = np.array([in_image[:, 0].min(), in_image[:, 1].max(),
                          in_image[:, 2].min(), in_image[:, 3].max()])  # fmt: skip
        shade_row = np.array([*LIGHT_BGR, settings.exposure * REFERENCE_DISTANCE_MM**2,
                              0.8, LIGHT_SOFTENING_MM**2])  # fmt: skip
        _shade(img, labels, zbuf, normals, union, _materials(scene, settings.glints), cam_row,
               shade_row, LIGHTS_CK_MM, _ENCODE_LUT)  # fmt: skip
    # 3. Mucus over markers, visible fractions.
    cover = {k: 1.0 for k in scene.hidden_markers}
    if settings.occluder_marker is not None:
        cover.setdefault(settings.occluder_marker, settings.occluded_fraction)
    visible = np.zeros(2)
    for k in range(2):
        rows = np.nonzero(prims[:, 1] == LABEL_MARKER0 + k)[0]
        if len(rows) == 0:
            continue  # behind the near plane
        alone = marker_alone_px(prims, boxes, rows[0], cam_row, near, w, h)
        if alone == 0:
            continue
        box = clip_boxes(boxes[rows[0] : rows[0] + 1], 0, w, 0, h)[0]
        if k in cover:
            p0, a = prims[rows[0], 2:5], prims[rows[0], 5:8]
            axis_uv = cam.project(p0 + prims[rows[0], 8] * a) - cam.project(p0)
            norm = float(np.linalg.norm(axis_uv))
            axis_uv = axis_uv / norm if norm > 1e-6 else np.array([1.0, 0.0])
            uv = np.clip(np.round(cam.project(p0)), [0, 0], [w - 1, h - 1]).astype(int)
            light_dn = 255.0 * gain * shade[uv[1], uv[0], :3]  # DN of white tissue there
            paint_mucus_blob(img, labels, LABEL_MARKER0 + k, LABEL_OCCLUDER, box, axis_uv,
                             cover[k], settings.occluder_seed + k, light_dn)  # fmt: skip
        shown = np.count_nonzero(labels[box[2] : box[3], box[0] : box[1]] == LABEL_MARKER0 + k)
        visible[k] = min(1.0, shown / alone)
    # 4. What the optics and the sensor add.
    if settings.optics_blur_sigma_px > 0:
        s = settings.optics_blur_sigma_px
        ksize = 3 if s < 0.8 else 2 * math.ceil(3 * s) + 1
        img = np.asarray(cv2.GaussianBlur(img, (ksize, ksize), s), dtype=np.uint8)
    if settings.noise_sigma_dn > 0:
        tile = noise_tile(settings.noise_sigma_dn, h, w, _NOISE_MARGIN_PX)
        oy, ox = (int(x) for x in rng.integers(0, _NOISE_MARGIN_PX, 2))
        noisy = cv2.add(img, tile[oy : oy + h, ox : ox + w], dtype=cv2.CV_8U)
        img = np.asarray(noisy, dtype=np.uint8)
    # Ground truth.
    lens = scene.model.instrument.lens_sigma_mm
    centres = np.array([centreline_ck(scene.model, scene.q_ins, lens + mk.centre_from_lens_mm)
                        for mk in scene.markers])  # fmt: skip
    lens_ck = scene.model.point_ck(scene.q_ins, lens)[0]
    return RenderedFrame(
        image_bgr=img,
        labels=labels,
        marker_uv_px=np.array([cam.project(c) for c in centres]),
        marker_visible_fraction=visible,
        lens_uv_px=cam.project(lens_ck),
        marker_ck_mm=centres,
    )


# ------------------------------------------------------------------------ scenes, bench, samples


@lru_cache(maxsize=1)
def _default_scenario() -> tuple[Scenario, float]:
    from octscan.config import load_config
    from octscan.scan.scenario import build_scenario

    config = load_config(None)
    return build_scenario(config), config.robot.sheath_radius_mm


def default_scene(q: FloatArray | None = None, **changes: object) -> EndoscopeScene:
    """The scene of ``configs/default.yaml`` at configuration q (5,) (default: q_initial).

    ``changes`` replace fields of the scene (e.g. ``hidden_markers=(0,)``).
    """
    sc, sheath_radius_mm = _default_scenario()
    q = sc.q_initial if q is None else _finite_vector("q", q, 5)
    fields: dict[str, object] = {
        "camera": sc.camera,
        "camera_position_c0_mm": np.array([q[3], q[4], 0.0]),
        "model": sc.model,
        "q_ins": q[:3],
        "plane": sc.plane,
        "tube": TubeSpec(probe_radius_mm=sheath_radius_mm),
    }
    fields.update(changes)
    return EndoscopeScene(**fields)  # type: ignore[arg-type]


def benchmark_render(
    n_frames: int = 300, settings: RenderSettings | None = None
) -> dict[str, float]:
    """Time ``render_endoscope`` on the default scene with the probe and camera moving.

    Returns median, p99 and mean frame time [ms] and the number of frames; the first frames
    (JIT compilation, texture generation) are rendered before timing.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    settings = settings or RenderSettings()
    base = default_scene()
    q0 = np.array([*base.q_ins, 0.0, 0.0])
    rng = np.random.default_rng(0)
    scenes = []
    for k in range(n_frames):
        phase = 2.0 * math.pi * k / max(n_frames, 1)
        q = q0 + [0.3 * math.sin(phase), 0.2 * math.cos(phase), 3.0 * math.sin(2 * phase),
                  4.0 * math.sin(phase), 3.0 * math.cos(phase)]  # fmt: skip
        scenes.append(default_scene(q))
    for scene in scenes[:3]:
        render_endoscope(scene, settings, rng)
    times = []
    for scene in scenes:
        t0 = time.perf_counter()
        render_endoscope(scene, settings, rng)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    return {
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "n_frames": float(n_frames),
    }


def contact_q(q: FloatArray | None = None, depth_below_mm: float = 0.0) -> FloatArray:
    """Configuration (5,) of the default scene with the sheath at the lens in the tissue.

    d is changed so that the sheath sinks ``depth_below_mm`` into the tissue (0: it just
    touches); the other coordinates are those of ``q`` (default: q_initial).
    """
    scene = default_scene(q)
    out = np.array([*scene.q_ins, *scene.camera_position_c0_mm[:2]])
    lens = scene.model.instrument.lens_sigma_mm
    slope = float(scene.plane.m @ scene.model.R_ck_ch[:, 2])
    if abs(slope) < 1e-6:
        raise ValueError("the channel runs parallel to the tissue: insertion cannot reach it")
    for _ in range(30):  # Newton on d: the lens height is affine in d (along the channel axis)
        t_c0 = scene.model.point_ck(out[:3], lens)[0] + scene.camera_position_c0_mm
        gap = scene.plane.signed_height_mm(t_c0) - scene.tube.probe_radius_mm + depth_below_mm
        out[2] -= gap / slope
        if abs(gap) < 1e-9:
            break
    return out


def write_samples(out_dir: Path) -> list[Path]:
    """Write the sample images into ``out_dir`` and return their paths.

    ``twin_endoscope.png``: the default view (with 1.5 DN of sensor noise);
    ``twin_endoscope_glints_occlusion.png``: alpha = 0.25 rad, beta = 1.8 rad, camera moved by
    (3, -3) mm, the probe pressed 0.3 mm into the tissue, wet glints, half of marker 1 under
    mucus (noise 1.5 DN).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    paths = [out_dir / "twin_endoscope.png", out_dir / "twin_endoscope_glints_occlusion.png"]
    plain = render_endoscope(default_scene(), RenderSettings(noise_sigma_dn=1.5), rng)
    q = contact_q(np.array([0.25, 1.8, 50.0, 3.0, -3.0]), depth_below_mm=0.3)
    busy = render_endoscope(
        default_scene(q, penetration_mm=0.3),
        RenderSettings(glints=True, occluder_marker=1, occluded_fraction=0.5, noise_sigma_dn=1.5),
        rng,
    )
    for path, frame in zip(paths, [plain, busy], strict=True):
        if not cv2.imwrite(str(path), frame.image_bgr):
            raise OSError(f"cannot write {path}")
    return paths
