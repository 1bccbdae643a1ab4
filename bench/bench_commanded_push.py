"""Benchmark: how far past the tissue surface the controller commands the lens.

The commanded push of a step is the depth of the lens of the *commanded* q (the model's
kinematics at q_cmd) below the height at which the sheath just touches the true plane,
r sin(n, m) - m^T (t_c0 - P0), 0 when above. A rigid tissue absorbs it (the lens rests on the
surface for the B-scans and the ground truth), so none of a scan's metrics shows it; a real
robot would press the tissue by that much (docs/interpretations.md, the push bound).

    python bench/bench_commanded_push.py                  # the model-mode cases
    python bench/bench_commanded_push.py --images         # and the images-mode ones (minutes)
    python bench/bench_commanded_push.py --set control.max_push_mm=null   # without the bound
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from octscan.config import Config, load_config
from octscan.scan.metrics import scan_metrics
from octscan.scan.result import Q_COLUMNS, ScanResult
from octscan.scan.scenario import Scenario, build_scenario
from octscan.sim.runner import run_scan

FAR_POLYLINE = ["path.kind=image_polyline", "path.image_points=[[100,100],[200,120]]"]
# Paths 0 and 2 of bench/bench_path_check_agreement.py --seed 1 (their first points 190 and
# 230 px from the probe's start at (252, 257) px).
POLYLINE = "path.kind=image_polyline"
BENCH_S1_P0 = [POLYLINE, "path.image_points=[[427.5,320.0],[538.5,384.0],[631.6,472.2]]"]
BENCH_S1_P2 = [POLYLINE, "path.image_points=[[464.6,347.7],[519.7,417.6],[602.4,450.4]]"]
SPACED = "path.bscan_spacing_mm=1.0"
IMAGES = "perception.mode=images"
CASES: dict[str, list[str]] = {
    "circle": [],
    "far_polyline": [*FAR_POLYLINE, SPACED],
    "bench_s1_p0": [*BENCH_S1_P0, SPACED],
    "bench_s1_p2": [*BENCH_S1_P2, SPACED],
}
IMAGES_CASES: dict[str, list[str]] = {
    "circle_images": [IMAGES, SPACED],
    "far_polyline_images": [*FAR_POLYLINE, SPACED, IMAGES],
    "bench_s1_p0_images": [*BENCH_S1_P0, SPACED, IMAGES],
    "bench_s1_p2_images": [*BENCH_S1_P2, SPACED, IMAGES],
}


def commanded_push_mm(scenario: Scenario, q_cmd: np.ndarray) -> float:
    """How far the commanded q puts the lens past the true surface, along m [mm] (0: above)."""
    probe = scenario.model.probe(q_cmd)
    plane = scenario.plane
    cos_nm = float(probe.n @ plane.m)
    touch_mm = scenario.config.robot.sheath_radius_mm * math.sqrt(max(0.0, 1.0 - cos_nm**2))
    return max(0.0, touch_mm - plane.signed_height_mm(probe.t_c0_oct))


def pushes(result: ScanResult) -> np.ndarray:
    """The commanded push after each step of ``result`` (its timeline's q) [mm]."""
    tl = result.timeline
    qs = np.array([tl[c] for c in Q_COLUMNS], dtype=float).T
    return np.array([commanded_push_mm(result.scenario, q) for q in qs])


def case(config: Config) -> dict[str, Any]:
    result = run_scan(build_scenario(config))
    push = pushes(result)
    metrics = scan_metrics(result)
    mode = np.array(result.timeline["mode"])
    track = mode != mode[0] if len(mode) else mode
    return {
        "steps": len(push),
        "done": result.done,
        "stopped_by": result.stopped_by,
        "coverage": metrics.get("path_coverage"),
        "contact_ratio": metrics.get("contact_ratio"),
        "push_max_mm": float(push.max()) if push.size else 0.0,
        "push_first9_max_mm": float(push[:9].max()) if push.size else 0.0,
        "push_tracking_median_mm": float(np.median(push[track])) if track.any() else 0.0,
        "push_tracking_max_mm": float(push[track].max()) if track.any() else 0.0,
        # The true robot's: the sheath's penetration that the rigid tissue absorbed, in the
        # imaging plane (model mode: the model at the true q; images mode: the twin's).
        "true_pushed_max_mm": float(np.nanmax(result.column("pushed_mm"))) if push.size else 0.0,
        "true_pushed_first9_max_mm": float(np.nanmax(result.column("pushed_mm")[:9]))
        if push.size
        else 0.0,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", action="store_true", help="also the images-mode cases")
    parser.add_argument("--only", action="append", help="run only this case (repeatable)")
    parser.add_argument("--set", action="append", default=[], help="override for every case")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    cases = dict(CASES, **(IMAGES_CASES if args.images else {}))
    out = {}
    for name, sets in cases.items():
        if args.only and name not in args.only:
            continue
        out[name] = case(load_config(None, [*sets, *args.set]))
        print(name, json.dumps(out[name]), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
