"""The tissue side of the endoscope image: texture, printed ChArUco board, lighting, mucus.

Plane coordinates (a, b) [mm] are measured from the *anchor*, the point where the optical axis of
F_c0 meets the tissue plane, along the plane's ``in_plane_axes()`` (u, v): a point of the surface
is ``anchor + a u + b v`` in F_c0. u is close to the image's x (right), v to its y (down), so the
texture appears roughly upright in the endoscope image.

The texture is an image over the rectangle |a| <= extent_w / 2, |b| <= extent_h / 2: texel
(row i, column j) has its centre at a = (j + 0.5) / res - extent_w / 2, b = (i + 0.5) / res -
extent_h / 2 with res texels per mm. Its four channels are B, G, R (the albedo, encoded with
GAMMA) and a wetness map (0..255) that modulates the specular glints. It is generated once per
seed and board, then cached: the renderer (:mod:`octscan.twin.endoscope_render`) only warps it.
This module also holds the cached shading of the plane, its wet glints, the trough of a probe
pressed into it, mucus blobs and the sensor-noise tile. The board's layout and pose on the plane
are :mod:`octscan.world.tissue_board` (the 3D view draws them too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt

from octscan.kinematics.camera import PinholeCamera
from octscan.types import FloatArray
from octscan.world.scene import TissuePlane, plane_anchor_c0_mm
from octscan.world.tissue_board import BoardSpec

U8Array = npt.NDArray[np.uint8]
F32Array = npt.NDArray[np.float32]

LIGHT_BGR = (0.80, 0.92, 1.00)
"""Colour of the endoscope's warm light (B, G, R)."""
GAMMA = 1.0 / 2.2
"""Image encoding, as a camera's: DN = 255 * linear^GAMMA. The texture is stored encoded, so a
product of albedo and irradiance is a product of encoded values: no per-frame power."""
REFERENCE_DISTANCE_MM = 90.0
"""Distance at which a surface facing the light receives unit irradiance (exposure 1)."""


@dataclass(frozen=True)
class TextureSpec:
    """Size, resolution and seed of the procedural tissue texture."""

    seed: int = 0
    texels_per_mm: float = 6.0
    extent_mm: tuple[float, float] = (360.0, 300.0)
    """Width along u and height along v [mm], centred on the anchor; beyond it, it is mirrored."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.texels_per_mm) and 1.0 <= self.texels_per_mm <= 20.0):
            raise ValueError(f"texels_per_mm must lie in [1, 20], got {self.texels_per_mm}")
        w, h = self.extent_mm
        if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
            raise ValueError(f"texture extent_mm must be positive and finite, got {self.extent_mm}")
        if w * h * self.texels_per_mm**2 > 40e6:
            raise ValueError("texture would exceed 40 Mtexels; lower texels_per_mm or extent_mm")


def texture_origin_ab_mm(spec: TextureSpec) -> tuple[float, float]:
    """Plane coordinates (a, b) [mm] of the centre of texel (0, 0)."""
    half = 0.5 / spec.texels_per_mm
    return half - spec.extent_mm[0] / 2.0, half - spec.extent_mm[1] / 2.0


def tissue_texture_bgrw(spec: TextureSpec, board: BoardSpec) -> U8Array:
    """The cached texture (H, W, 4) uint8: B, G, R albedo and wetness; read-only."""
    return _texture(spec, board)


@lru_cache(maxsize=4)
def _texture(spec: TextureSpec, board: BoardSpec) -> U8Array:
    res = spec.texels_per_mm
    w_px = int(round(spec.extent_mm[0] * res))
    h_px = int(round(spec.extent_mm[1] * res))
    rng = np.random.default_rng(spec.seed)
    albedo, wet = _mucosa(rng, h_px, w_px, res)
    _print_board(albedo, wet, board, spec)
    out = np.empty((h_px, w_px, 4), np.uint8)
    out[..., :3] = np.clip(255.0 * albedo**GAMMA + 0.5, 0, 255)
    out[..., 3] = np.clip(wet * 255.0 + 0.5, 0, 255)
    out.setflags(write=False)
    return out


def _noise(rng: np.random.Generator, h: int, w: int, scale_px: float) -> F32Array:
    """Smooth value noise of unit variance whose features are about ``scale_px`` texels."""
    gh, gw = max(2, int(h / scale_px) + 3), max(2, int(w / scale_px) + 3)
    small = rng.standard_normal((gh, gw)).astype(np.float32)
    if scale_px > 3:
        # Cubic up-sampling of white noise leaves a faint grid at large factors; blurring the
        # coarse grid by about one cell first removes it, for the price of a small image.
        small = np.asarray(cv2.GaussianBlur(small, (0, 0), 0.8), np.float32)
    big = np.asarray(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), np.float32)
    big -= big.mean()
    return np.asarray(big / (big.std() + 1e-6), dtype=np.float32)


def _mucosa(rng: np.random.Generator, h: int, w: int, res: float) -> tuple[F32Array, F32Array]:
    """Albedo (H, W, 3) BGR in 0..1 and wetness (H, W) of a colonic-mucosa-like surface."""
    # Salmon-pink mucosa; redness and brightness drift over a few cm (blood supply, folds).
    base = np.array([0.15, 0.21, 0.72], np.float32)
    redness = _noise(rng, h, w, 25.0 * res)
    bright = 0.6 * _noise(rng, h, w, 12.0 * res) + 0.4 * _noise(rng, h, w, 4.0 * res)
    fine = 0.6 * _noise(rng, h, w, 0.6 * res) + 0.4 * _noise(rng, h, w, 1.5)
    # Shallow folds: bands a few mm wide bent by the low-frequency noise.
    jj = np.arange(w, dtype=np.float32)[None, :]
    ii = np.arange(h, dtype=np.float32)[:, None]
    phase = (0.8 * jj + 0.6 * ii) * np.float32(2.0 * np.pi / (14.0 * res)) + 3.0 * redness
    folds = np.sin(phase)
    lum = 1.0 + 0.09 * bright + 0.05 * fine + 0.03 * folds
    albedo = np.empty((h, w, 3), np.float32)
    tint = np.array([-0.02, -0.03, 0.03], np.float32)
    redness = np.clip(redness, -1.5, 1.5)
    for ch in range(3):
        albedo[..., ch] = (base[ch] + tint[ch] * redness) * lum
    # Vessels: thin sharp superficial capillaries and broad blurred submucosal veins. Blood
    # absorbs green and blue most, so the vessels are darker red / purple, never saturated blue.
    for layer, (count, width_mm, blur_mm, absorb) in enumerate(
        [(10, 0.35, 0.07, (0.45, 0.6, 0.3)), (7, 1.1, 0.5, (0.25, 0.35, 0.3))]
    ):
        mask = np.zeros((h, w), np.float32)
        for _ in range(count):
            _draw_vessel(mask, rng, res, width_mm * (0.6 + 0.8 * rng.random()), layer == 0)
        mask = np.asarray(cv2.GaussianBlur(mask, (0, 0), max(0.5, blur_mm * res)), np.float32)
        for ch in range(3):
            albedo[..., ch] *= 1.0 - absorb[ch] * mask
    # Wetness: a film over everything, thicker in patches, with small mucus droplets.
    drops = np.clip((_noise(rng, h, w, 1.2 * res) - 1.6) * 1.5, 0.0, 1.0)
    wet = np.clip(0.45 + 0.25 * _noise(rng, h, w, 8.0 * res), 0.0, 1.0) * (0.5 + 0.5 * drops)
    return np.clip(albedo, 0.0, 1.0), np.asarray(wet + 0.5 * drops, dtype=np.float32)


def _draw_vessel(
    mask: F32Array, rng: np.random.Generator, res: float, width_mm: float, branches: bool
) -> None:
    """A smoothed random walk, with a few thinner branches, drawn into ``mask`` (in place)."""
    h, w = mask.shape
    stack = [(rng.random() * w, rng.random() * h, rng.random() * 2 * np.pi, width_mm, 0)]
    while stack:
        x, y, heading, width, depth = stack.pop()
        pts = [(x, y)]
        turn = 0.0
        for _ in range(int(rng.integers(20, 70))):
            turn = 0.9 * turn + 0.03 * rng.standard_normal()
            heading += turn
            x += math.cos(heading) * 1.5 * res
            y += math.sin(heading) * 1.5 * res
            pts.append((x, y))
            if branches and depth < 2 and rng.random() < 0.08:
                side = 1.0 if rng.random() < 0.5 else -1.0
                stack.append((x, y, heading + side * 0.7, width * 0.6, depth + 1))
        poly = np.round(np.array(pts) * 4.0).astype(np.int32)  # 2 fractional bits
        thickness = max(1, int(round(width * res)))
        cv2.polylines(mask, [poly], False, 1.0, thickness, cv2.LINE_AA, shift=2)


def _print_board(albedo: F32Array, wet: F32Array, board: BoardSpec, spec: TextureSpec) -> None:
    """Print the board, with a white quiet zone of half a square, into the texture (in place)."""
    res = spec.texels_per_mm
    width_mm, height_mm = board.size_mm
    margin = 0.5 * board.square_mm * res
    # Outer corner of the board in texel-edge coordinates (texel j spans [j, j + 1)).
    e0x = (board.centre_offset_mm[0] - width_mm / 2.0 + spec.extent_mm[0] / 2.0) * res
    e0y = (board.centre_offset_mm[1] - height_mm / 2.0 + spec.extent_mm[1] / 2.0) * res
    h, w = wet.shape
    if (
        min(e0x, e0y) < margin
        or e0x + width_mm * res + margin > w
        or (e0y + height_mm * res + margin > h)
    ):
        raise ValueError("the board (with its margin) does not fit in the tissue texture extent")
    # Draw at 4x and shrink by area averaging (crisp, not aliased), then place it with a
    # sub-texel shift: board-image pixel X (centres at integers) holds the board point
    # x_b = (X + 0.5) / k_mm, and texel j's centre is x_b = (j + 0.5 - e0x) / res.
    bw, bh = int(round(width_mm * res)), int(round(height_mm * res))
    printed = board.charuco_board().generateImage((4 * bw, 4 * bh), marginSize=0, borderBits=1)
    small = cv2.resize(printed.astype(np.float32) / 255.0, (bw, bh), interpolation=cv2.INTER_AREA)
    kx, ky = bw / (width_mm * res), bh / (height_mm * res)
    warp = np.array([[kx, 0.0, (0.5 - e0x) * kx - 0.5], [0.0, ky, (0.5 - e0y) * ky - 0.5]])
    ink = cv2.warpAffine(
        small, warp, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=1.0,
    )  # fmt: skip
    # The sheet: the board and its white margin, with a slightly blurred edge.
    sheet = np.zeros((h, w), np.float32)
    x0, y0 = int(round(e0x - margin)), int(round(e0y - margin))
    x1 = int(round(e0x + width_mm * res + margin)) - 1
    y1 = int(round(e0y + height_mm * res + margin)) - 1
    cv2.rectangle(sheet, (x0, y0), (x1, y1), 1.0, -1)
    sheet = np.asarray(cv2.GaussianBlur(sheet, (0, 0), 0.8), np.float32)
    # Off-white paper and near-black ink; 12 % of the tissue's shading shows through, as on a
    # thin sheet lying on wet mucosa.
    lum = albedo.mean(axis=2) / 0.36
    white = np.array([0.86, 0.89, 0.91], np.float32)
    black = np.array([0.025, 0.025, 0.03], np.float32)
    for ch in range(3):
        paper = (black[ch] + (white[ch] - black[ch]) * ink) * (0.88 + 0.12 * lum)
        albedo[..., ch] = albedo[..., ch] * (1.0 - sheet) + paper * sheet
    wet *= 1.0 - 0.4 * sheet


def noise_tile(
    sigma_dn: float, height_px: int, width_px: int, margin_px: int
) -> npt.NDArray[np.int16]:
    """Cached Gaussian sensor noise (H + margin, W + margin, 3) int16 [DN], read-only.

    A frame adds a crop at a random offset: drawing 1 M normal samples per frame would cost more
    than the rest of the frame, and crops at different offsets are independent white noise.
    """
    return _noise_tile(float(sigma_dn), int(height_px), int(width_px), int(margin_px))


@lru_cache(maxsize=2)
def _noise_tile(sigma_dn: float, h: int, w: int, margin: int) -> npt.NDArray[np.int16]:
    rng = np.random.default_rng(12345)
    tile = np.round(rng.standard_normal((h + margin, w + margin, 3)) * sigma_dn)
    out = np.clip(tile, -255, 255).astype(np.int16)
    out.setflags(write=False)
    return out


def tissue_homography(
    camera: PinholeCamera, plane: TissuePlane, t_c0_ck_mm: FloatArray, spec: TextureSpec
) -> FloatArray:
    """Texel (column j, row i, 1) -> pixel of the camera at ``t_c0_ck_mm``, (3, 3).

    Texel (j, i) is the plane point o + j u / res + i v / res, o that of texel (0, 0); in F_ck
    it is that minus t_c0_ck, and K maps it to the image.
    """
    u, v = plane.in_plane_axes()
    res = spec.texels_per_mm
    a0, b0 = texture_origin_ab_mm(spec)
    origin_ck = plane_anchor_c0_mm(plane) + a0 * u + b0 * v - t_c0_ck_mm
    return np.asarray(camera.K @ np.column_stack([u / res, v / res, origin_ck]))


@lru_cache(maxsize=4)
def tissue_maps(
    camera: PinholeCamera, m: tuple[float, float, float], power: float
) -> tuple[F32Array, F32Array, tuple[int, int, int, int]]:
    """Cached shading (H, W, 4) and specular lobe (box, 3) of the plane, and the lobe's box.

    For a light at the camera, pixel ray r = (x, y, 1) meets the plane at distance
    h |r| / (-m.r) with cos(incidence) = -m.r / |r|, h the camera's height above the plane:
    irradiance = ref^2 (-m.r)^3 / (|r|^3 h^2). Only h depends on the camera's translation, so
    the map (times vignetting and the light's colour, GAMMA-encoded; 4th channel 0) is cached
    and a frame scales it by (exposure / h^2)^GAMMA. The lobe is the wet surface's specular
    reflection around the mirror point (r along -m), a sharp core and a broad sheen, in DN of
    the light's colour at h = ref, over the box (u0, u1, v0, v1) where it exceeds 1/250.
    """
    w, h = camera.width_px, camera.height_px
    x = ((np.arange(w) - camera.cx_px) / camera.fx_px)[None, :]
    y = ((np.arange(h) - camera.cy_px) / camera.fy_px)[:, None]
    norm = np.sqrt(x * x + y * y + 1.0)
    cos_inc = np.maximum(-(m[0] * x + m[1] * y + m[2]) / norm, 0.0)
    # Vignetting: cos^p of the field angle (optics and the light guides' beam), and a faster
    # roll-off past the image circle of the lens, which darkens the corners.
    rho = np.sqrt(((np.arange(w) - (w - 1) / 2)[None, :] / (w / 2)) ** 2
                  + ((np.arange(h) - (h - 1) / 2)[:, None] / (w / 2)) ** 2)  # fmt: skip
    vignette = norm ** (-power) / (1.0 + (rho / 1.08) ** 8)
    irr = cos_inc**3 * vignette * REFERENCE_DISTANCE_MM**2
    out = np.zeros((h, w, 4), np.float32)
    for ch in range(3):
        out[..., ch] = (irr * LIGHT_BGR[ch]) ** GAMMA
    lobe = (0.9 * cos_inc**2500 + 0.35 * cos_inc**150) * vignette
    ys, xs = np.nonzero(lobe > 4e-3)
    if len(xs) == 0:
        return out, np.zeros((0, 0, 3), np.float32), (0, 0, 0, 0)
    u0, u1, v0, v1 = int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1
    lobe_dn = lobe[v0:v1, u0:u1, None] * (255.0 * np.array(LIGHT_BGR))[None, None, :]
    return out, lobe_dn.astype(np.float32), (u0, u1, v0, v1)


@lru_cache(maxsize=4)
def _facets(seed: int, spec: TextureSpec) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Micro-facets of the wet mucosa: plane coordinates (N, 2) [mm], tilts (N, 2), sizes (N,)."""
    rng = np.random.default_rng(seed)
    n = 1500
    ab = (rng.random((n, 2)) - 0.5) * np.array(spec.extent_mm)
    return ab, rng.normal(0.0, 0.2, (n, 2)), rng.uniform(0.6, 1.4, n)


@lru_cache(maxsize=16)
def _spot(sigma_px: float) -> F32Array:
    r = int(math.ceil(3 * sigma_px))
    g = np.exp(-(np.arange(-r, r + 1) ** 2) / (2 * sigma_px**2))
    return np.outer(g, g).astype(np.float32)


def add_spot(img: U8Array, u: float, v: float, sigma_px: float, gain: float) -> None:
    """Add a Gaussian highlight of peak ``gain`` (1 = 255 DN) in the light's colour, in place."""
    k = _spot(round(max(sigma_px, 0.3), 1))
    r = k.shape[0] // 2
    ui, vi = int(round(u)), int(round(v))
    h, w = img.shape[:2]
    u0, u1, v0, v1 = max(ui - r, 0), min(ui + r + 1, w), max(vi - r, 0), min(vi + r + 1, h)
    if u0 >= u1 or v0 >= v1:
        return
    patch = k[v0 - vi + r : v1 - vi + r, u0 - ui + r : u1 - ui + r, None] * (255.0 * gain)
    roi = img[v0:v1, u0:u1].astype(np.float32) + patch * np.array(LIGHT_BGR, np.float32)
    img[v0:v1, u0:u1] = np.minimum(roi, 255.0).astype(np.uint8)


def add_wet_glints(
    img: U8Array,
    wet: U8Array,
    camera: PinholeCamera,
    plane: TissuePlane,
    t_c0_ck_mm: FloatArray,
    exposure: float,
    vignetting_power: float,
    spec: TextureSpec,
    facet_seed: int,
    random_count: int,
    rng: np.random.Generator,
) -> None:
    """Wet highlights of the tissue, added to img (encoded, in place) before the instrument.

    The mirror spot, broken up by ``wet`` (the warped wetness channel over the lobe's box);
    micro-facets fixed on the tissue that glint when they face the camera (they flash on and
    off as the camera moves); ``random_count`` small random ones near the mirror spot, drawn
    from ``rng`` (moving mucus). Highlights are added in encoded units, which saturate anyway.
    """
    m = np.asarray(plane.m, dtype=float)
    height = plane.signed_height_mm(t_c0_ck_mm)
    _, lobe, (u0, u1, v0, v1) = tissue_maps(camera, (m[0], m[1], m[2]), vignetting_power)
    gain = exposure * (REFERENCE_DISTANCE_MM / height) ** 2
    if u1 > u0:
        # sheen = lobe * gain * (0.15 + 0.85 wet / 255), added with saturation (OpenCV: fast).
        wet3 = cv2.cvtColor(wet, cv2.COLOR_GRAY2BGR)
        sheen = cv2.multiply(lobe, wet3, scale=0.85 * gain / 255.0, dtype=cv2.CV_32F)
        sheen = cv2.scaleAdd(lobe, 0.15 * gain, sheen)
        img[v0:v1, u0:u1] = cv2.add(img[v0:v1, u0:u1], sheen, dtype=cv2.CV_8U)
    u, v = plane.in_plane_axes()
    ab, tilt, size = _facets(facet_seed, spec)
    pts = plane_anchor_c0_mm(plane) - t_c0_ck_mm + ab[:, :1] * u + ab[:, 1:] * v
    normals = m + tilt[:, :1] * u + tilt[:, 1:] * v
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dist = np.linalg.norm(pts, axis=1)
    cos_v = np.maximum(-(normals * pts).sum(axis=1) / dist, 0.0)
    power = cos_v**800 * exposure * (REFERENCE_DISTANCE_MM / dist) ** 2
    for i in np.nonzero((power > 0.04) & (pts[:, 2] > 1.0))[0]:
        uv = camera.project(pts[i])
        add_spot(img, uv[0], uv[1], 0.5 * size[i] * 90.0 / dist[i] + 0.3, min(power[i], 1.2))
    mirror = camera.project(-m)
    if np.all(np.isfinite(mirror)):
        for _ in range(random_count):
            uv = mirror + rng.normal(0.0, 70.0, 2)
            add_spot(img, uv[0], uv[1], rng.uniform(0.6, 1.3), rng.uniform(0.5, 1.1))


def shade_contact_trough(
    img: U8Array, camera: PinholeCamera, plane_row: FloatArray, axis_ck: FloatArray,
    radius_mm: float, penetration_mm: float, near_mm: float,
) -> None:  # fmt: skip
    """Darken the trough a probe pressed ``penetration_mm`` into the tissue leaves (in place).

    ``axis_ck`` (N, 3) samples the probe's axis in F_ck; plane_row = [m, m . P_ck]. The trough
    runs under the samples whose sheath reaches the surface; it is wider and deeper the more
    the tissue is pressed in (its slopes, lit at grazing incidence, look darker).
    """
    m, mp = plane_row[:3], plane_row[3]
    heights = axis_ck @ m - mp
    touching = heights - radius_mm <= 1e-6
    if not touching.any():
        return
    feet = axis_ck[touching] - heights[touching, None] * m[None, :]
    feet = feet[feet[:, 2] > near_mm]
    if len(feet) == 0:
        return
    uv = np.array([camera.project(f) for f in feet])
    width_px = camera.fx_px * (radius_mm + 2.0 * penetration_mm + 0.4) / feet[:, 2].mean()
    pad = int(3 * width_px) + 2
    h, w = img.shape[:2]
    u0, v0 = max(int(uv[:, 0].min()) - pad, 0), max(int(uv[:, 1].min()) - pad, 0)
    u1, v1 = min(int(uv[:, 0].max()) + pad, w), min(int(uv[:, 1].max()) + pad, h)
    if u0 >= u1 or v0 >= v1:
        return
    mask = np.zeros((v1 - v0, u1 - u0), np.float32)
    poly = np.round((uv - [u0, v0]) * 4).astype(np.int32)
    cv2.polylines(mask, [poly], False, 1.0, max(1, int(2 * width_px)), cv2.LINE_AA, shift=2)
    mask = cv2.GaussianBlur(mask, (0, 0), max(0.7, 0.6 * width_px))
    depth = min(0.45, 0.15 + 0.2 * penetration_mm)
    roi = img[v0:v1, u0:u1].astype(np.float32) * (1.0 - depth * mask)[..., None]
    img[v0:v1, u0:u1] = roi.astype(np.uint8)


MUCUS_ALBEDO_BGR = (0.62, 0.72, 0.85)
"""Pale, yellowish pink (B, G, R, linear)."""


def paint_mucus_blob(
    img: U8Array, labels: U8Array, marker_label: int, blob_label: int,
    box: npt.NDArray[np.int64], axis_uv: FloatArray, fraction: float, seed: int,
    light_dn: FloatArray,
) -> None:  # fmt: skip
    """Paint an opaque mucus blob over ``fraction`` of a marker's pixels (all for 1), in place.

    The marker's pixels are those of ``labels`` equal to ``marker_label`` in ``box`` = [u0,
    u1, v0, v1); ``axis_uv`` is the marker's unit image axis; ``light_dn`` (3,) the DN a white
    tissue would have there. The blob is a slightly jagged ellipse, wider across the marker than
    along it, whose edge crosses the marker with ``fraction`` of its pixels behind; for 1 it
    encloses them all. Its pixels get ``blob_label``.
    """
    h, w = labels.shape
    u0, u1 = max(int(box[0]), 0), min(int(box[1]), w)
    v0, v1 = max(int(box[2]), 0), min(int(box[3]), h)
    ys, xs = np.nonzero(labels[v0:v1, u0:u1] == marker_label)
    if len(xs) == 0:
        return
    pts = np.column_stack([xs + u0, ys + v0]).astype(float)
    c = pts.mean(axis=0)
    spread = max(float(np.linalg.norm(pts - c, axis=1).max()), 2.0)
    jag = np.random.default_rng(seed).random(20)
    angles = np.linspace(0.0, 2.0 * np.pi, 20, endpoint=False)
    if fraction >= 1.0:
        r_along, r_across, centre = spread + 4.0, 1.2 * spread + 5.0, c
        scale = 1.0 + 0.3 * jag  # only outwards: every marker pixel stays covered
    else:
        r_along, r_across = 0.7 * spread + 3.0, 1.4 * spread + 5.0
        tau = float(np.quantile((pts - c) @ axis_uv, fraction))
        centre = c + (tau - r_along) * axis_uv
        scale = 1.0 + 0.06 * (jag - 0.5)
    across = np.array([-axis_uv[1], axis_uv[0]])
    poly = centre + scale[:, None] * (
        (r_along * np.cos(angles))[:, None] * axis_uv
        + (r_across * np.sin(angles))[:, None] * across
    )
    b0 = np.maximum(np.floor(poly.min(axis=0)).astype(int) - 2, 0)
    b1 = np.minimum(np.ceil(poly.max(axis=0)).astype(int) + 3, [w, h])
    if np.any(b0 >= b1):
        return
    mask = np.zeros((b1[1] - b0[1], b1[0] - b0[0]), np.uint8)
    cv2.fillPoly(mask, [np.round((poly - b0) * 4).astype(np.int32)], 255, cv2.LINE_8, shift=2)
    roi = img[b0[1] : b1[1], b0[0] : b1[0]]
    # Lit like the tissue there, domed: brighter inside, with a small highlight.
    inner = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    dome = 0.8 + 0.25 * np.sqrt(inner / max(float(inner.max()), 1.0))
    colour = np.array(MUCUS_ALBEDO_BGR) ** GAMMA * light_dn
    blob = np.clip(dome[..., None] * colour[None, None, :], 0, 255).astype(np.uint8)
    inside = mask > 0
    roi[inside] = blob[inside]
    labels[b0[1] : b1[1], b0[0] : b1[0]][inside] = blob_label
    hl = centre - 0.3 * r_along * axis_uv - 0.3 * r_across * across
    add_spot(img, hl[0], hl[1], 1.0, 0.5)
