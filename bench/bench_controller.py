"""Benchmark of the control step (kinematic mode): build + verified solve, the QP solve alone,
and the wall time of the whole circle-scan command.

    .venv/bin/python bench/bench_controller.py [--scans N] [--wall-runs N] [--json FILE]

Figures are medians and p99 over every step of N closed-loop circle scans (psi = 0, 33, 84 deg,
several seeds); the baseline, timed in the same run on the same QPs, is daqp alone (the exact
dense solver octscan falls back to). This is a benchmark, not a test: it asserts nothing and the
numbers depend on the machine; docs/results.md records them with the command.
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from octscan.config import load_config
from octscan.control.exact_solver import solve_exact
from octscan.control.osqp_solver import OsqpQpSolver
from octscan.control.verified_solver import VerifiedQpSolver
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {"step_ms_p99": 1.0, "solve_us_p99": 150.0, "circle_scan_wall_s": 3.0}


def pct(values: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "n": int(values.size)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scans", type=int, default=12)
    ap.add_argument("--wall-runs", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    # As `octscan sim run` does: keep the collector's passes short during the loops.
    gc.collect()
    gc.freeze()
    step_ms, solve_us, problems, sources = [], [], [], {"osqp": 0, "exact": 0, "hold": 0}
    for i in range(args.scans):
        psi = (0.0, 33.0, 84.0)[i % 3]
        cfg = load_config(None, [f"sim.normal_noise_cone_deg={psi}", f"sim.seed={i}"])
        result = run_scan(build_scenario(cfg), keep_problems=True)
        step_ms += result.timeline["step_ms"]
        solve_us += [1e3 * v for v in result.timeline["solve_ms"]]
        problems += result.problems
        for s in result.timeline["solver"]:
            sources[str(s)] += 1

    # The same QPs replayed in order, each through three solvers one after the other, so that
    # all three see the machine in the same state: the verified solve (osqp + polish + KKT
    # check + fallback), osqp alone (both warm-started along the sequence), and daqp alone
    # (the baseline).
    scenario = build_scenario(load_config())
    verified = VerifiedQpSolver(scenario.osqp, scenario.tolerances)
    solver = OsqpQpSolver(scenario.osqp)
    replay_us, osqp_us, daqp_us = [], [], []
    for p in problems:
        t0 = time.perf_counter()
        verified.solve(p)
        t1 = time.perf_counter()
        solver.solve(p)
        t2 = time.perf_counter()
        solve_exact(p)
        t3 = time.perf_counter()
        replay_us.append(1e6 * (t1 - t0))
        osqp_us.append(1e6 * (t2 - t1))
        daqp_us.append(1e6 * (t3 - t2))

    wall = []
    for _ in range(args.wall_runs):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "octscan.cli", "sim", "run"], check=True,
                       capture_output=True, cwd=ROOT)  # fmt: skip
        wall.append(time.perf_counter() - t0)

    report = {
        "steps": len(step_ms),
        "solver_sources": sources,
        "controller_step_ms": pct(np.array(step_ms)),
        "verified_solve_in_loop_us": pct(np.array(solve_us)),
        "verified_solve_replay_us": pct(np.array(replay_us)),
        "osqp_alone_us": pct(np.array(osqp_us)),
        "daqp_alone_us_baseline": pct(np.array(daqp_us)),
        "circle_scan_wall_s": {
            "median": float(np.median(wall)),
            "max": float(np.max(wall)),
            "runs": len(wall),
        },  # fmt: skip
    }
    base = report["daqp_alone_us_baseline"]
    for name in ("verified_solve_replay_us", "osqp_alone_us"):
        for q in ("p50", "p99"):
            report[f"ratio_{name.removesuffix('_us')}_to_daqp_{q}"] = report[name][q] / base[q]
    report["targets"] = {
        "step_ms_p99 <= 1.0": report["controller_step_ms"]["p99"] <= TARGETS["step_ms_p99"],
        "osqp solve alone p99 <= 150 us": report["osqp_alone_us"]["p99"] <= TARGETS["solve_us_p99"],
        "verified solve (replay) p99 <= 150 us": (
            report["verified_solve_replay_us"]["p99"] <= TARGETS["solve_us_p99"]
        ),
        "circle_scan_wall_s <= 3": report["circle_scan_wall_s"]["max"]
        <= TARGETS["circle_scan_wall_s"],
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
