"""Benchmark: does the path check's per-point verdict agree with the twin's run?

    .venv/bin/python bench/bench_path_check_agreement.py [--paths 10] [--seed 0] [--json out.json]
        [--only I ...]

``--paths`` random polylines are drawn in the 640 x 480 image (seeded): six in ten run towards
a random image corner, from 30-60 % of the way out from the centre to 85-100 % of it, through
a midpoint bent sideways by up to 40 px (they cross where the camera's range ends, so that both
verdicts occur on one path); the others start anywhere and go on with one or two strokes of
60-160 px in random directions. All are clipped to the frame. ``--draw strokes`` draws
them as an earlier version of this bench did: a start within 120 px of a corner for six in ten
(anywhere otherwise), then one or two strokes of 60-160 px, each clipped to the frame.
Each path is built as the service builds a drawn path (back-projected from the default start)
on the config of ``perception.mode: images``, whose twin has its model errors
(octscan.world.model_errors.TWIN_MODEL_ERRORS: backlash, J_c scale and rotation, lengths).

For each path:

1. the path check as it was (``errors=NO_MODEL_ERRORS``: the dry run on the ideal model) and as
   it is (the dry run on the model with the configured errors as its margin, the default), each
   with its own wall time;
2. the scan on the twin in process, through its images (perception.mode images, as ``sim run``
   runs it), with the check's resume rule: a point not reached after ``--steps-per-point``
   steps aimed at it (not counting the initial positioning) is given up and the scan goes on
   with the next point from where the robot is. (Algorithm 1 itself never skips: without the
   rule a run stays at its first unreachable point and every later point would count as
   unreached, which the check, resuming, does not predict.) A point is *reached* in the run
   when Algorithm 1's thresholds held at it (line 14, the controller's own estimates).

Both the checks and the run take one tracking step per desired point
(``path.bscan_spacing_mm`` pinned to ``path.spacing_mm``, as the check pins it itself: with the
default 0.1 mm sub-points a point would take ten steps of the run's 40-step budget per point,
and the verdict is per point either way), and neither has the stall watch
(``control.stall_timeout_s``): the resume rule stands in for it.

Per point the verdict (reachable or not) is compared with the run's outcome (reached or not):
agreement, false "reachable" (predicted reachable, not reached) and false "unreachable"
(predicted unreachable, reached), per path and overall, for both checks.

Then the check's own cost, before and after: ``--timing-repeats`` times each (interleaved, the
ideal check then the margin check) on three fixed paths of the default config in images mode —
the paper's circle, the test polyline, and bench_path_check_load's stroke near the top-left
corner — with the wall time of each check and its time per dry-run step (medians).

Target (exit 1 if missed): the check with the margin agrees on >= 95 % of all points.
``--paths 0`` measures the timing only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from octscan.config import load_config
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.path_check import PathCheck, check_path
from octscan.scan.scan_path import build_path, scan_scenario
from octscan.scan.scenario import Scenario, build_scenario
from octscan.scan.stepper import ScanStepper
from octscan.sim.twin_plant import TwinPlant
from octscan.world.model_errors import NO_MODEL_ERRORS

AGREEMENT_TARGET = 0.95
CORNER_SHARE = 0.6
"""Share of the paths drawn towards (``--draw corner``) or started near (``strokes``) a corner."""
CORNER_REACH_PX = 120.0
STROKE_PX = (60.0, 160.0)
FRAME_MARGIN_PX = 5.0


def draw_towards_corner(
    rng: np.random.Generator, width_px: int, height_px: int
) -> list[list[float]]:
    """``--draw corner`` (the default): see the module docstring."""
    lo = np.array([FRAME_MARGIN_PX, FRAME_MARGIN_PX])
    hi = np.array([width_px - 1 - FRAME_MARGIN_PX, height_px - 1 - FRAME_MARGIN_PX])
    if rng.random() < CORNER_SHARE:
        # Towards a corner: from 30-60 % of the way out from the centre to 85-100 %, bent
        # sideways by up to 40 px, across where the camera's range ends.
        centre = 0.5 * (lo + hi)
        corner = np.array([lo, [hi[0], lo[1]], [lo[0], hi[1]], hi])[rng.integers(4)]
        out = corner - centre
        side = np.array([-out[1], out[0]]) / np.linalg.norm(out)
        t0, t1 = rng.uniform(0.3, 0.6), rng.uniform(0.85, 1.0)
        middle = 0.5 * (t0 + t1)
        points = [centre + t * out for t in (t0, middle, t1)]
        points[1] = points[1] + rng.uniform(-40.0, 40.0) * side
    else:
        points = [rng.uniform(lo, hi)]
        for _ in range(int(rng.integers(1, 3))):
            angle = rng.uniform(0.0, 2.0 * np.pi)
            length = rng.uniform(*STROKE_PX)
            step = length * np.array([np.cos(angle), np.sin(angle)])
            points.append(points[-1] + step)
    return [[round(float(u), 1), round(float(v), 1)] for u, v in np.clip(points, lo, hi)]


def draw_strokes(rng: np.random.Generator, width_px: int, height_px: int) -> list[list[float]]:
    """``--draw strokes``: a start (near a corner for six in ten), then one or two strokes."""
    lo = np.array([FRAME_MARGIN_PX, FRAME_MARGIN_PX])
    hi = np.array([width_px - 1 - FRAME_MARGIN_PX, height_px - 1 - FRAME_MARGIN_PX])
    if rng.random() < CORNER_SHARE:
        corner = np.array([lo, [hi[0], lo[1]], [lo[0], hi[1]], hi])[rng.integers(4)]
        inwards = np.sign(0.5 * (lo + hi) - corner)
        start = corner + rng.uniform(0.0, CORNER_REACH_PX, 2) * inwards
    else:
        start = rng.uniform(lo, hi)
    points = [start]
    for _ in range(int(rng.integers(1, 3))):
        angle = rng.uniform(0.0, 2.0 * np.pi)
        length = rng.uniform(*STROKE_PX)
        points.append(np.clip(points[-1] + length * np.array([np.cos(angle), np.sin(angle)]),
                              lo, hi))  # fmt: skip
    return [[round(float(u), 1), round(float(v), 1)] for u, v in points]


DRAWS = {"corner": draw_towards_corner, "strokes": draw_strokes}


def twin_run(scan: Scenario, steps_per_point: int) -> tuple[list[bool], int, float]:
    """The scan on the twin's images with the check's resume rule: reached per point, steps, s."""
    n_points = len(scan.path_axis_mm)
    control = scan.config.control
    budget = control.initial_positioning_steps + n_points * (steps_per_point + 1)
    # No stall watch (control.stall_timeout_s): the resume rule gives each point its budget, as
    # the check does; the watch would end the run at the first stuck point.
    update = {"max_steps": budget, "stall_timeout_s": math.inf}
    scan = replace(scan, config=scan.config.model_copy(
        update={"control": control.model_copy(update=update)}))  # fmt: skip
    start = time.perf_counter()
    sensing = ImageSensing(scan, TwinPlant(scan.config))
    stepper = ScanStepper(scan, sensing)
    spent = [0] * n_points
    free = control.initial_positioning_steps
    try:
        while not stepper.progress.done:
            k = stepper.progress.k
            if stepper.step() is None:
                break
            progress = stepper.progress
            if progress.k != k or progress.done:
                continue
            spent[k] += 1
            if spent[k] - (free if k == 0 else 0) >= steps_per_point:
                if k + 1 >= n_points:
                    break
                skip_point(stepper)
    finally:
        sensing.close()
    return list(stepper.progress.reached), stepper.steps, time.perf_counter() - start


def skip_point(stepper: ScanStepper) -> None:
    """Go on with the next point, positioning on it (as the check resumes past a point)."""
    progress = stepper.progress
    progress.k += 1
    progress._held_last = False  # the next step positions, as after any step that did not hold
    if hasattr(progress, "j"):
        progress.j = 1  # the next point's first sub-point (control/sub_points.py)


def compare(check: PathCheck, reached: list[bool]) -> dict[str, Any]:
    predicted = [p.reachable for p in check.per_point]
    n_points = len(predicted)
    agree = sum(p == r for p, r in zip(predicted, reached, strict=True))
    return {
        "points": n_points,
        "agree": agree,
        "agreement": agree / n_points,
        "false_reachable": sum(p and not r for p, r in zip(predicted, reached, strict=True)),
        "false_unreachable": sum(r and not p for p, r in zip(predicted, reached, strict=True)),
        "predicted_reachable": sum(predicted),
        "check_wall_time_s": round(check.wall_time_s, 4),
        "check_steps": check.steps,
        "unreachable_reasons": sorted({s.reason for s in check.stretches if not s.reachable}),
    }


TIMING_PATHS_PX = {
    "polyline": [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]],
    "corner": [[12.0, 14.0], [70.0, 18.0], [120.0, 40.0], [60.0, 90.0], [20.0, 120.0]],
}
"""The test polyline (tests/service/test_path_check.py) and bench_path_check_load's CORNER_PATH;
the circle is the preset."""


def check_times(repeats: int) -> dict[str, Any]:
    """Wall time and time per step of the ideal and the margin check, medians of ``repeats``."""
    from octscan.scan.path_check import scan_path_of

    base = build_scenario(load_config(None, ["perception.mode=images"]))
    scans = {"circle": scan_scenario(base, scan_path_of(base))}
    for name, points in TIMING_PATHS_PX.items():
        scans[name] = scan_scenario(base, build_path(base, points, base.q_initial, None))
    check_path(scans["polyline"], max_total_steps=20)  # warm up (imports, osqp's first solve)
    out: dict[str, Any] = {}
    for name, scan in scans.items():
        walls: dict[str, list[float]] = {"ideal": [], "margin": []}
        steps = {}
        for _ in range(repeats):
            for kind, errors in (("ideal", NO_MODEL_ERRORS), ("margin", None)):
                c = check_path(scan, errors=errors)
                walls[kind].append(c.wall_time_s)
                steps[kind] = c.steps
        out[name] = {
            "points": len(scan.path_axis_mm),
            **{
                kind: {
                    "steps": steps[kind],
                    "wall_time_s_median": float(np.median(walls[kind])),
                    "us_per_step_median": float(np.median(walls[kind]) / steps[kind] * 1e6),
                }
                for kind in walls
            },
        }
        print(
            f"check time {name} ({out[name]['points']} points): ideal "
            f"{out[name]['ideal']['wall_time_s_median']:.3f} s / {steps['ideal']} steps, margin "
            f"{out[name]['margin']['wall_time_s_median']:.3f} s / {steps['margin']} steps",
            flush=True,
        )
    return out


def _bits(values: list[bool]) -> str:
    return "".join("1" if v else "0" for v in values)


def bench(
    paths: int,
    seed: int,
    steps_per_point: int,
    repeats: int,
    draw: str = "corner",
    only: list[int] | None = None,
) -> dict[str, Any]:
    config = load_config(None, ["perception.mode=images", f"sim.seed={seed}"])
    # One tracking step per desired point, as the check takes (see the module docstring).
    path_cfg = config.path.model_copy(update={"bscan_spacing_mm": config.path.spacing_mm})
    base = build_scenario(config.model_copy(update={"path": path_cfg}))
    rng = np.random.default_rng(seed)
    runs = []
    for i in range(paths):
        points = DRAWS[draw](rng, base.camera.width_px, base.camera.height_px)
        if only is not None and i not in only:
            continue  # drawn all the same, so that path i is the same path with or without it
        scan = scan_scenario(base, build_path(base, points, base.q_initial, None))
        ideal = check_path(scan, max_steps_per_point=steps_per_point, errors=NO_MODEL_ERRORS)
        margin = check_path(scan, max_steps_per_point=steps_per_point)
        reached, steps, run_s = twin_run(scan, steps_per_point)
        one = {
            "path": i,
            "image_points": points,
            "run_steps": steps,
            "run_wall_time_s": round(run_s, 2),
            "run_reached": sum(reached),
            "ideal": compare(ideal, reached),
            "margin": compare(margin, reached),
            "verdicts": {
                "run": _bits(reached),
                "ideal": _bits([p.reachable for p in ideal.per_point]),
                "margin": _bits([p.reachable for p in margin.per_point]),
            },
        }
        runs.append(one)
        print(
            f"path {i}: {one['ideal']['points']} points, run reached {sum(reached)} "
            f"({steps} steps, {run_s:.1f} s); agreement ideal "
            f"{one['ideal']['agreement']:.3f} (false reachable {one['ideal']['false_reachable']}, "
            f"false unreachable {one['ideal']['false_unreachable']}, "
            f"{ideal.wall_time_s:.2f} s), margin {one['margin']['agreement']:.3f} "
            f"(false reachable {one['margin']['false_reachable']}, false unreachable "
            f"{one['margin']['false_unreachable']}, {margin.wall_time_s:.2f} s)",
            flush=True,
        )
    overall = {}
    for name in ("ideal", "margin"):
        rows = [r[name] for r in runs]
        points = sum(r["points"] for r in rows)
        agree = sum(r["agree"] for r in rows)
        times = [r["check_wall_time_s"] for r in rows]
        overall[name] = {
            "points": points,
            "agree": agree,
            "agreement": agree / points if points else float("nan"),
            "false_reachable": sum(r["false_reachable"] for r in rows),
            "false_unreachable": sum(r["false_unreachable"] for r in rows),
            "check_wall_time_s_median": float(np.median(times)) if times else float("nan"),
            "check_wall_time_s_max": max(times, default=float("nan")),
        }
    timing = check_times(repeats) if repeats > 0 else {}
    return {
        "paths": paths,
        "seed": seed,
        "draw": draw,
        "check_timing": timing,
        "steps_per_point": steps_per_point,
        "runs": runs,
        "overall": overall,
        "target": {
            "margin_agreement_ge_0_95": paths == 0
            or overall["margin"]["agreement"] >= AGREEMENT_TARGET
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paths", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps-per-point", type=int, default=40,
                    help="steps at a point before it is given up (the check's rule)")  # fmt: skip
    ap.add_argument("--draw", choices=sorted(DRAWS), default="corner")
    ap.add_argument("--timing-repeats", type=int, default=5)
    ap.add_argument("--only", type=int, action="append",
                    help="run only path I of the draw (repeatable)")  # fmt: skip
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.paths < 0:
        print("error: --paths must be >= 0", file=sys.stderr)
        return 2
    if args.timing_repeats < 0:
        print("error: --timing-repeats must be >= 0", file=sys.stderr)
        return 2
    if args.steps_per_point < 1:
        print("error: --steps-per-point must be >= 1", file=sys.stderr)
        return 2
    if args.only and not all(0 <= i < args.paths for i in args.only):
        print(f"error: --only takes path indices in 0 .. {args.paths - 1}", file=sys.stderr)
        return 2
    out = bench(args.paths, args.seed, args.steps_per_point, args.timing_repeats, args.draw,
                args.only)  # fmt: skip
    for name, o in out["overall"].items() if args.paths else ():
        print(
            f"{name}: agreement {o['agree']}/{o['points']} = {o['agreement']:.3f}, false "
            f"reachable {o['false_reachable']}, false unreachable {o['false_unreachable']}, "
            f"check time median {o['check_wall_time_s_median']:.2f} s, max "
            f"{o['check_wall_time_s_max']:.2f} s"
        )
    ok = out["target"]["margin_agreement_ge_0_95"]
    print(f"{'PASS' if ok else 'FAIL'}  margin agreement >= {AGREEMENT_TARGET}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
