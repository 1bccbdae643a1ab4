"""Benchmark of the running scan's along-path image: built afresh against from its column cache.

    .venv/bin/python bench/bench_along_path.py [--bscans 600] [--new 30] [--json out.json]

The console asks for the running scan's along-path image every 1.5 s; the web process builds it
from the scan's tracking B-scans so far (``WebRuntime.along_path_png``). ``--bscans`` B-scans of
the twin (``synthesize_bscan``, the probe in contact along a line, 0.1 mm apart) are stacked
afresh (every B-scan's contact detected again, as before the cache) and then from a column cache
that already holds all but the last ``--new`` (as at a poll, 75 B-scans after the one before at
50 Hz). A circle scan at the defaults holds about 2,080 tracking B-scans by its end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from octscan.config import load_config
from octscan.scan.report import TrackedBScan, along_path_image
from octscan.twin.oct_bscan import synthesize_bscan
from octscan.twin.simulator import bscan_settings
from octscan.world.scene import TissuePlane

PLANE = TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0.0, 0.0, 40.0]))


def line_bscans(n: int) -> list[TrackedBScan]:
    """n B-scans in contact along the x axis of PLANE, 0.1 mm apart, n = y (parallel)."""
    settings = bscan_settings(load_config(None))
    rng = np.random.default_rng(0)
    R = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    out = []
    for i in range(n):
        s = 0.1 * i
        lens = np.array([s, 0.0, 40.0 - settings.sheath_outer_radius_mm + 0.05])
        b = synthesize_bscan(lens, R, PLANE, settings, rng)
        out.append(TrackedBScan(
            polar=b.polar, start_radius_mm=settings.sheath_inner_radius_mm,
            depth_pixel_mm=settings.depth_pixel_mm, k=i, s_mm=s,
            q=np.array([0.0, 0.0, 30.0 + s, 0.0, 0.0]), lens_c0_mm=lens, n=R[:, 2],
            time_s=0.02 * i, contact_state=int(b.contact_state),
        ))  # fmt: skip
    return out


def bench(n: int, new: int, repeats: int = 3) -> dict[str, float | int]:
    bscans = line_bscans(n)
    fresh, cached = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        along_path_image(bscans, 0.1, max_gap_mm=0.2)
        fresh.append(time.perf_counter() - t)
        cache: dict[int, object] = {}
        along_path_image(bscans[: n - new], 0.1, max_gap_mm=0.2, column_cache=cache)
        t = time.perf_counter()
        along_path_image(bscans, 0.1, max_gap_mm=0.2, column_cache=cache)
        cached.append(time.perf_counter() - t)
    f, c = statistics.median(fresh), statistics.median(cached)
    return {
        "bscans": n, "new": new, "afresh_ms": round(f * 1e3, 1),
        "afresh_per_bscan_ms": round(f * 1e3 / n, 3), "from_cache_ms": round(c * 1e3, 1),
        "ratio": round(f / c, 1),
    }  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bscans", type=int, default=600)
    ap.add_argument("--new", type=int, default=30)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if not 0 < args.new <= args.bscans:
        ap.error("need 0 < --new <= --bscans")
    out = bench(args.bscans, args.new)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
