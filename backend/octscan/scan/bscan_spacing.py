"""How far apart the tracking B-scans were on the tissue, and which image columns they fill.

- **Spacing**: the distance on the tissue between the lens positions of consecutive tracking
  B-scans, their difference projected onto the tissue plane (normal m): ||(I - m m^T) dt||.
  The positions are the timeline's (the ground truth in the simulation and on the twin, the
  registered estimate on a robot without one).
- **Columns**: the along-path image has one column per ``width_mm`` of arc length s along the
  path, over [0, path length]. Each B-scan sits at the arc length of its lens position projected
  onto the path (:func:`arc_length_on_path`). A column is *measured* when a B-scan lies in it,
  *filled* when it has none but a B-scan lies within ``reach_mm`` of its centre (it shows that
  one, :mod:`octscan.scan.report`), and a *gap* otherwise: the report's along-path image passes
  reach = the B-scan spacing, so a gap is a column whose centre is farther than
  ``path.bscan_spacing_mm`` along the path from every B-scan.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from octscan.types import FloatArray


def on_tissue_spacings_mm(positions_mm: FloatArray, normal: FloatArray | None) -> FloatArray:
    """(N-1,) distances between consecutive positions (N, 3), in the plane of ``normal``.

    ``normal`` None: the 3D distances (the tissue plane unknown).
    """
    p = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    d = np.diff(p, axis=0)
    if normal is not None:
        m = np.asarray(normal, dtype=np.float64)
        m = m / np.linalg.norm(m)
        d = d - np.outer(d @ m, m)
    return np.asarray(np.linalg.norm(d, axis=1), dtype=np.float64)


def spacing_stats(spacings_mm: FloatArray) -> dict[str, float | None]:
    """Median, p95 and max of the spacings (None without two B-scans)."""
    v = np.asarray(spacings_mm, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
    }


def arc_length_on_path(
    points_mm: FloatArray, path_mm: FloatArray, s_hint_mm: FloatArray, window_mm: float
) -> FloatArray:
    """(N,) arc length s of each point (N, 3) projected onto the polyline ``path_mm`` (K, 3).

    Only the segments within ``window_mm`` of arc length of each point's hint (the desired
    point it aimed at) are candidates: a closed path's start and end are one place, and the
    hint tells which one a B-scan belongs to.
    """
    pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    path = np.asarray(path_mm, dtype=np.float64).reshape(-1, 3)
    hint = np.asarray(s_hint_mm, dtype=np.float64).reshape(-1)
    if len(path) < 2 or len(pts) == 0:
        return np.zeros(len(pts))
    a, seg = path[:-1], np.diff(path, axis=0)
    length = np.linalg.norm(seg, axis=1)
    s_start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    # Each point's candidates: the segments that start within the window of its hint, and the
    # one before (it may end inside). (N, W) indices; W is the widest window's count.
    first = np.maximum(np.searchsorted(s_start, hint - window_mm) - 1, 0)
    last = np.searchsorted(s_start, hint + window_mm, side="right")
    width = max(1, int(np.max(last - first)))
    idx = first[:, None] + np.arange(width)[None, :]
    valid = idx < last[:, None]
    idx = np.minimum(idx, len(seg) - 1)
    rel = pts[:, None, :] - a[idx]
    safe = np.where(length > 0, length, 1.0)[idx]
    u = np.clip(np.einsum("nwd,nwd->nw", rel, seg[idx]) / safe**2, 0.0, 1.0)
    dist = np.linalg.norm(rel - u[:, :, None] * seg[idx], axis=2)
    s_seg = s_start[idx] + u * length[idx]
    dist = np.where(valid & (np.abs(s_seg - hint[:, None]) <= window_mm), dist, np.inf)
    rows = np.arange(len(pts))
    best = np.argmin(dist, axis=1)
    # No segment in the window (a hint off the path): the hint itself.
    none = ~np.isfinite(dist[rows, best])
    return np.asarray(np.where(none, hint, s_seg[rows, best]), dtype=np.float64)


def column_fill(
    s_mm: FloatArray, path_length_mm: float, width_mm: float, reach_mm: float
) -> dict[str, int]:
    """Columns of ``width_mm`` over [0, path length]: measured, filled and gap (module doc)."""
    n_cols = max(1, math.ceil(path_length_mm / width_mm - 1e-9))
    s = np.sort(np.asarray(s_mm, dtype=np.float64))
    if s.size == 0:
        return {"columns": n_cols, "measured": 0, "filled": 0, "gaps": n_cols}
    bins = np.clip(np.floor(s / width_mm).astype(np.int64), 0, n_cols - 1)
    measured = np.zeros(n_cols, dtype=bool)
    measured[bins] = True
    centres = width_mm * (np.arange(n_cols) + 0.5)
    pos = np.clip(np.searchsorted(s, centres), 1, max(s.size - 1, 1))
    nearest = np.minimum(
        np.abs(s[np.minimum(pos - 1, s.size - 1)] - centres),
        np.abs(s[np.minimum(pos, s.size - 1)] - centres),
    )
    filled = ~measured & (nearest <= reach_mm + 1e-9)
    return {
        "columns": n_cols,
        "measured": int(measured.sum()),
        "filled": int(filled.sum()),
        "gaps": int(n_cols - measured.sum() - filled.sum()),
    }


def bscan_spacing_metrics(
    positions_mm: FloatArray,
    s_hint_mm: FloatArray,
    path_mm: FloatArray,
    normal: FloatArray | None,
    bscan_spacing_mm: float,
) -> dict[str, Any]:
    """The spacing statistics and column counts of the tracking B-scans (``sim run``)."""
    path = np.asarray(path_mm, dtype=np.float64).reshape(-1, 3)
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    window = 5.0 + 2.0 * float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1), initial=0))
    s = arc_length_on_path(positions_mm, path, s_hint_mm, window)
    stats = spacing_stats(on_tissue_spacings_mm(positions_mm, normal))
    fill = column_fill(s, length, bscan_spacing_mm, bscan_spacing_mm)
    out: dict[str, Any] = {f"bscan_spacing_mm_{k}": v for k, v in stats.items()}
    out.update({f"bscan_columns_{k}": v for k, v in fill.items()})
    return out
