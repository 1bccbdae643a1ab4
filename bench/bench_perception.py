"""Benchmark of perception from images (issue 4): the control path and the board, per step.

    .venv/bin/python bench/bench_perception.py [--repeats 3] [--glints] [--json out.json]

The paper's circle is scanned once in ``perception.mode: images`` on the in-process twin (model
errors on), recording every input of the estimator: the endoscope frames (JPEG, as the bridge
sends them), the B-scans and the joint configurations. The recording is then replayed
``--repeats`` times through a fresh :class:`~octscan.perception.estimator.ImageEstimator`, timing

- the **control path** of each step: markers (windowed search, the whole frame while a marker is
  lost) + Kalman filters + registration QP + the B-scan's contact detection; target p99 <= 5 ms;
- the **board** of each new frame (ChArUco detection, solvePnP, the path carried into the
  frame), which runs at the camera rate off the control path; target p99 <= 15 ms;
- a **baseline** in the same loop: decoding the frame's JPEG, the least any consumer of the
  camera does, so that the figures can be read against the machine's speed at the time;
- then the same replay with ``perception.board_worker: true``: the board on its own thread
  beside the loop (as the service runs it), replayed at the camera's pace (one control period of
  20 ms per step), to show the control path's time while the board runs on the other core.

Exit status 1 if a target is missed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from octscan.config import load_config
from octscan.perception.estimator import ImageEstimator
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

CONTROL_PATH_P99_MS = 5.0
BOARD_P99_MS = 15.0


def record(overrides: list[str]) -> tuple[Any, list[tuple[Any, ...]], tuple[Any, ...]]:
    """Scan once; return the scenario, each step's estimator inputs and the start's."""
    calls: list[tuple[Any, ...]] = []
    start: list[tuple[Any, ...]] = []
    original_step, original_start = ImageEstimator.step, ImageEstimator.start

    def step(self: ImageEstimator, *args: Any, **kwargs: Any) -> Any:
        calls.append((args, kwargs))
        return original_step(self, *args, **kwargs)

    def begin(self: ImageEstimator, *args: Any, **kwargs: Any) -> Any:
        start.append((args, kwargs))
        return original_start(self, *args, **kwargs)

    ImageEstimator.step, ImageEstimator.start = step, begin  # type: ignore[method-assign]
    try:
        scenario = build_scenario(load_config(None, ["perception.mode=images", *overrides]))
        run_scan(scenario)
    finally:
        ImageEstimator.step, ImageEstimator.start = original_step, original_start  # type: ignore[method-assign]
    return scenario, calls, start[0]


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "n": int(a.size),
        "median_ms": round(float(np.median(a)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "max_ms": round(float(a.max()), 3),
    }


def replay(
    scenario: Any,
    calls: list[tuple[Any, ...]],
    start: tuple[Any, ...],
    repeats: int,
    worker: bool = False,
) -> dict[str, Any]:
    lim = scenario.controller.limits
    drawn = start_drawn_px(scenario)
    config = scenario.config
    if worker:
        perception = config.perception.model_copy(update={"board_worker": True})
        config = config.model_copy(update={"perception": perception})
    control, board, baseline = [], [], []
    for _ in range(repeats):
        est = ImageEstimator(config, scenario.model, lim.q_min, lim.q_max, drawn)
        est.start(*start[0], **start[1])
        next_step = time.perf_counter()
        for args, kwargs in calls:
            if worker:  # the loop's pace: one step per control period
                next_step += config.twin.control_period_s
                time.sleep(max(0.0, next_step - time.perf_counter()))
            frame = args[2]
            if frame is not None:
                t0 = time.perf_counter()
                cv2.imdecode(np.frombuffer(frame.data, dtype=np.uint8), cv2.IMREAD_COLOR)
                baseline.append((time.perf_counter() - t0) * 1e3)
            out = est.step(*args, **kwargs)
            control.append(out.control_path_s * 1e3)
            if out.board is not None:
                board.append(out.board_s * 1e3)
        est.close()
    c, b, base = _stats(control), _stats(board), _stats(baseline)
    c["over_baseline_median"] = round(c["median_ms"] / base["median_ms"], 2)
    b["over_baseline_median"] = round(b["median_ms"] / base["median_ms"], 2)
    return {
        "control_path": c,
        "board": b,
        "baseline_jpeg_decode": base,
        "targets": {"control_path_p99_ms": CONTROL_PATH_P99_MS, "board_p99_ms": BOARD_P99_MS},
        "pass": bool(c["p99_ms"] <= CONTROL_PATH_P99_MS and b["p99_ms"] <= BOARD_P99_MS),
    }


def start_drawn_px(scenario: Any) -> np.ndarray:
    """The drawn path, as :class:`~octscan.scan.image_sensing.ImageSensing` draws it."""
    q0 = scenario.q_initial
    camera0 = np.array([q0[3], q0[4], 0.0])
    return np.array([scenario.camera.project(p - camera0) for p in scenario.path_axis_mm])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--glints", action="store_true", help="glints and 3 DN sensor noise")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    overrides = ["twin.render.glints=true", "twin.render.noise_sigma_dn=3"] if args.glints else []
    scenario, calls, start = record(overrides)
    results = {
        "steps": len(calls),
        "render": overrides,
        **replay(scenario, calls, start, args.repeats),
        "board_worker": replay(scenario, calls, start, 1, worker=True),
    }
    results["pass"] = bool(results["pass"] and results["board_worker"]["pass"])
    text = json.dumps(results, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0 if results["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
