"""Ray casting of the endoscope's instrument: primitives, screen boxes, a z-buffered kernel.

Frames and units (docs/glossary.md): everything here lives in the current camera frame F_ck, in
mm; pixels follow :class:`~octscan.kinematics.camera.PinholeCamera` (pixel centres at integer
(u, v); ``cam`` rows are [fx, fy, cx, cy] [px]). sigma is the arc length along the instrument's
axis from the base of the bending section [mm] (negative on the straight shaft).

1. :func:`instrument_primitives` approximates the instrument by cylinders with flat ends and
   spheres: the shaft from the channel exit (cut into pieces whose depth grows by <= 40 %),
   chords of the constant-curvature bending section with spheres filling the joints, the
   straight probe ending in a hemisphere, and the two marker sleeves as wider cylinders around
   the axis. Every row carries the sigma range it spans, and the tube is cut at the sleeves'
   ends, so the pieces a sleeve encloses are known.
2. :func:`screen_boxes` drops the primitives that reach the near plane (Z < near) and bounds
   each other one by a pixel box [u0, u1) x [v0, v1), the projection of its 3D axis-aligned
   bounding box; :func:`clip_boxes` clamps the boxes to a window.
3. :func:`raycast`, a numba kernel, intersects the ray X = t (x, y, 1) of every pixel of a box
   (t is the depth Z [mm]) with that primitive and keeps per pixel the nearest hit (a z-buffer:
   no painter's ordering), provided it lies beyond the near plane and above the undeformed
   tissue plane m . X = m . P (given in F_ck). It writes the pixel's label (``LABEL_*``), depth
   [mm] and unit outward normal in F_ck; colouring the winners is the renderer's job
   (:mod:`octscan.twin.endoscope_render`).
4. :func:`marker_alone_px` ray-casts one marker sleeve with only the tube it sits on (no tissue):
   the pixel count against which the marker's visible fraction is measured.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from numba import njit

from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.robot import RobotModel
from octscan.types import FloatArray

if TYPE_CHECKING:
    from octscan.twin.endoscope_render import EndoscopeScene

LABEL_TISSUE, LABEL_INSTRUMENT, LABEL_PROBE, LABEL_MARKER0, LABEL_MARKER1, LABEL_OCCLUDER = range(6)
"""Values of :attr:`~octscan.twin.endoscope_render.RenderedFrame.labels`; marker k has label
LABEL_MARKER0 + k (the kernel writes the instrument's; the renderer adds the occluder's)."""
FAR_MM = 1e30
"""No-hit depth [mm]: fastmath kernels may not compare with inf."""


# --------------------------------------------------------------------------- instrument geometry


def centreline_ck(model: RobotModel, q_ins: FloatArray, sigma_mm: float) -> FloatArray:
    """Instrument axis point in F_ck at arc length sigma from the bending base, (3,) [mm].

    sigma < 0 lies on the straight shaft (``point_ck`` extrapolates the arc there instead).
    """
    if sigma_mm >= 0.0:
        return model.point_ck(q_ins, sigma_mm)[0]
    return model.point_ck(q_ins, 0.0)[0] + sigma_mm * model.R_ck_ch[:, 2]


def _cyl(
    rows: list[list[float]], label: int, p0: FloatArray, p1: FloatArray, r: float,
    sig: tuple[float, float],
) -> None:  # fmt: skip
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length > 1e-9:
        a = axis / length
        rows.append([0, label, *p0, *a, length, r, *sig])


def _sphere(rows: list[list[float]], label: int, c: FloatArray, r: float, sig: float) -> None:
    rows.append([1, label, *c, 0.0, 0.0, 1.0, 0.0, r, sig, sig])


def instrument_primitives(scene: EndoscopeScene, near_mm: float) -> FloatArray:
    """Cylinders (flat ends) and spheres of the instrument in F_ck, (N, 12).

    Columns: kind (0 cylinder, 1 sphere), label, p0 or centre (3) [mm], unit axis (3), length
    [mm], radius [mm], and the arc-length range [sigma0, sigma1] [mm] a cylinder spans (a
    sphere: its centre's twice). The tube is cut at the markers' ends, so that the pieces a
    sleeve encloses are known (:func:`marker_alone_px`).
    """
    model, q, tube = scene.model, scene.q_ins, scene.tube
    s_mm = model.instrument.bending_length_mm
    lens = model.instrument.lens_sigma_mm
    r_ins, r_probe = tube.instrument_radius_mm, tube.probe_radius_mm
    rows: list[list[float]] = []
    ends = [lens + mk.centre_from_lens_mm + h * mk.length_mm for mk in scene.markers
            for h in (-0.5, 0.5)]  # fmt: skip

    def cut(knots: FloatArray) -> FloatArray:
        inner = [e for e in ends if knots[0] < e < knots[-1]]
        return np.unique(np.concatenate([knots, inner]))

    # Shaft (sigma in [-d, 0]): clipped where its bounding box would reach the near plane, and
    # cut into pieces whose depth grows by <= 40 % so that their screen boxes stay tight.
    a_ch = model.R_ck_ch[:, 2]
    base = model.point_ck(q, 0.0)[0]
    d = float(q[2])
    z_min = near_mm + r_ins
    s_lo = -d
    if base[2] - d * a_ch[2] < z_min:
        s_lo = (z_min - base[2]) / a_ch[2] if a_ch[2] > 1e-9 else math.inf
    if s_lo < 0.0:
        z_lo, z_hi = base[2] + s_lo * a_ch[2], base[2]
        n = 1 if z_hi <= z_lo else min(12, math.ceil(math.log(z_hi / z_lo) / math.log(1.4)))
        cuts = cut(np.linspace(s_lo, 0.0, max(n, 1) + 1))
        for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
            _cyl(rows, LABEL_INSTRUMENT, base + s0 * a_ch, base + s1 * a_ch, r_ins, (s0, s1))
    # Bending section: chords every <= 5.7 deg of bending (they stray < 0.03 mm from the arc
    # at the sharpest bend), spheres fill the joints' cracks.
    n_arc = max(2, min(40, math.ceil(abs(float(q[1])) / 0.1)))
    sig = cut(np.linspace(0.0, s_mm, n_arc + 1))
    arc = [model.point_ck(q, float(x))[0] for x in sig]
    for k in range(len(sig) - 1):
        _cyl(rows, LABEL_INSTRUMENT, arc[k], arc[k + 1], r_ins, (sig[k], sig[k + 1]))
        if k > 0:
            _sphere(rows, LABEL_INSTRUMENT, arc[k], r_ins, sig[k])
    # Probe: straight from inside the instrument's end to a hemispherical tip.
    sig_tip = lens + max(tube.tip_length_mm - r_probe, 0.0)
    knots = cut(np.array([s_mm, sig_tip]))
    pts = [arc[-1], *(model.point_ck(q, float(x))[0] for x in knots[1:])]
    for k in range(len(knots) - 1):
        _cyl(rows, LABEL_PROBE, pts[k], pts[k + 1], r_probe, (knots[k], knots[k + 1]))
    _sphere(rows, LABEL_PROBE, pts[-1], r_probe, sig_tip)
    for k in range(len(scene.markers)):
        e0, e1 = ends[2 * k], ends[2 * k + 1]
        p0, p1 = centreline_ck(model, q, e0), centreline_ck(model, q, e1)
        _cyl(rows, LABEL_MARKER0 + k, p0, p1, scene.markers[k].radius_mm, (e0, e1))
    return np.array(rows, dtype=float).reshape(-1, 12)


def screen_boxes(
    prims: FloatArray, camera: PinholeCamera, near_mm: float
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Drop primitives reaching the near plane; unclamped pixel boxes [u0, u1, v0, v1) of the rest.

    A box bounds the projection of the primitive's 3D axis-aligned bounding box (conservative:
    with all its corners in front of the camera, the projection of a convex set lies within the
    hull of its corners' projections).
    """
    p0, a, length, r = prims[:, 2:5], prims[:, 5:8], prims[:, 8:9], prims[:, 9:10]
    p1 = p0 + a * length
    lo = np.minimum(p0, p1) - r
    hi = np.maximum(p0, p1) + r
    keep = lo[:, 2] >= near_mm
    prims, lo, hi = prims[keep], lo[keep], hi[keep]
    out = np.empty((len(prims), 4), np.int64)
    for axis, (f, c) in enumerate([(camera.fx_px, camera.cx_px), (camera.fy_px, camera.cy_px)]):
        cand = np.stack([lo[:, axis] / lo[:, 2], lo[:, axis] / hi[:, 2],
                         hi[:, axis] / lo[:, 2], hi[:, axis] / hi[:, 2]])  # fmt: skip
        out[:, 2 * axis] = np.floor(f * cand.min(axis=0) + c) - 1
        out[:, 2 * axis + 1] = np.ceil(f * cand.max(axis=0) + c) + 2
    return np.ascontiguousarray(prims), out


# ----------------------------------------------------------------------------------- ray casting


def clip_boxes(
    boxes: npt.NDArray[np.int64], u0: int, u1: int, v0: int, v1: int
) -> npt.NDArray[np.int64]:
    out = boxes.copy()
    out[:, 0:2] = np.clip(out[:, 0:2], u0, u1)
    out[:, 2:4] = np.clip(out[:, 2:4], v0, v1)
    return out


@njit(cache=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"}, nogil=True)
def raycast(labels, zbuf, normals, prims, boxes, cam, plane, near, origin):  # noqa: C901
    """Z-buffered ray casting of the primitives into labels, zbuf, normals (in place).

    Each primitive is intersected with the rays of the pixels in its box; the nearest hit in
    front of the near plane and above the tissue wins the pixel. Pixel (u, v) is element
    [v - origin[1], u - origin[0]] of the arrays, so that a window of the image (even off it)
    can be rendered alone. cam = [fx, fy, cx, cy]; plane = [m (3), m . P_ck]: a hit X is
    hidden when m . X < plane[3] (below the tissue). zbuf holds depths Z [mm], normals the
    unit outward normals in F_ck; shading is a separate pass over the winners only.
    """
    ifx, ify = 1.0 / cam[0], 1.0 / cam[1]
    for k in range(prims.shape[0]):
        kind, lab = int(prims[k, 0]), int(prims[k, 1])
        px, py, pz = prims[k, 2], prims[k, 3], prims[k, 4]
        ax, ay, az = prims[k, 5], prims[k, 6], prims[k, 7]
        length, r = prims[k, 8], prims[k, 9]
        pa = px * ax + py * ay + pz * az
        qx, qy, qz = px - pa * ax, py - pa * ay, pz - pa * az  # p0 without its axial part
        c_perp = qx * qx + qy * qy + qz * qz - r * r
        c_sph = px * px + py * py + pz * pz - r * r
        for v in range(boxes[k, 2], boxes[k, 3]):
            dy = (v - cam[3]) * ify
            row = v - origin[1]
            for u in range(boxes[k, 0], boxes[k, 1]):
                col = u - origin[0]
                dx = (u - cam[2]) * ifx
                dd = dx * dx + dy * dy + 1.0  # ray X = t (dx, dy, 1): t is the depth Z
                t = FAR_MM
                nx = ny = nz = 0.0
                if kind == 1:
                    b = dx * px + dy * py + pz
                    disc = b * b - dd * c_sph
                    if disc < 0.0:
                        continue
                    t = (b - math.sqrt(disc)) / dd
                    nx, ny, nz = (t * dx - px) / r, (t * dy - py) / r, (t - pz) / r
                else:
                    da = dx * ax + dy * ay + az
                    aa = dd - da * da
                    if aa > 1e-12:
                        b = dx * qx + dy * qy + qz
                        disc = b * b - aa * c_perp
                        if disc >= 0.0:
                            ts = (b - math.sqrt(disc)) / aa
                            s = ts * da - pa
                            if 0.0 <= s <= length:
                                t = ts
                                nx = (ts * dx - px - s * ax) / r
                                ny = (ts * dy - py - s * ay) / r
                                nz = (ts - pz - s * az) / r
                    if abs(da) > 1e-12:
                        for end in range(2):
                            cap = end * length
                            tc = (cap + pa) / da
                            if near < tc < t:
                                hx = tc * dx - px - cap * ax
                                hy = tc * dy - py - cap * ay
                                hz = tc - pz - cap * az
                                if hx * hx + hy * hy + hz * hz <= r * r:
                                    t = tc
                                    sign = 1.0 if end == 1 else -1.0
                                    nx, ny, nz = sign * ax, sign * ay, sign * az
                if not (near < t < FAR_MM):
                    continue
                if t >= zbuf[row, col]:
                    continue
                if t * (plane[0] * dx + plane[1] * dy + plane[2]) - plane[3] < 0.0:
                    continue  # below the undeformed tissue surface: the ray met the tissue first
                zbuf[row, col] = t
                labels[row, col] = lab
                normals[row, col, 0] = nx
                normals[row, col, 1] = ny
                normals[row, col, 2] = nz


def marker_alone_px(
    prims: FloatArray, boxes: npt.NDArray[np.int64], i: int, cam_row: FloatArray, near_mm: float,
    w: int, h: int,
) -> int:  # fmt: skip
    """Pixels marker primitive i covers with only the tube pieces inside it.

    No tissue, no other part of the instrument, no blob; pixels off the image count, up to one
    image size away.
    """
    u0, u1 = (int(x) for x in np.clip(boxes[i, :2], -w, 2 * w))
    v0, v1 = (int(x) for x in np.clip(boxes[i, 2:], -h, 2 * h))
    if u0 >= u1 or v0 >= v1:
        return 0
    sig0, sig1 = prims[i, 10], prims[i, 11]
    eps = 1e-9
    inside = np.where(
        prims[:, 0] == 1,
        (prims[:, 10] - prims[:, 9] >= sig0 - eps) & (prims[:, 10] + prims[:, 9] <= sig1 + eps),
        (prims[:, 10] >= sig0 - eps) & (prims[:, 11] <= sig1 + eps),
    )
    carrier = (prims[:, 1] < LABEL_MARKER0) & inside
    sel = [*np.nonzero(carrier)[0], i]
    labels = np.zeros((v1 - v0, u1 - u0), np.uint8)
    zbuf = np.full(labels.shape, FAR_MM, np.float32)
    normals = np.empty((*labels.shape, 3), np.float32)
    no_tissue = np.array([0.0, 0.0, 0.0, -1.0])
    raycast(labels, zbuf, normals, prims[sel], clip_boxes(boxes[sel], u0, u1, v0, v1), cam_row,
             no_tissue, near_mm, np.array([u0, v0], np.int64))  # fmt: skip
    return int(np.count_nonzero(labels == prims[i, 1]))
