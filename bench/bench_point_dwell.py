"""How long a completing scan dwells at one point: the margin of ``control.stall_timeout_s``.

Over Table I's runs (psi = 0, 33, 62, 84 deg, seeds 0..N-1, the paper's circle, ``sim run``'s
in-process kinematic simulation), the most steps any point took from the step k arrived at it to
the step it advanced (after the initial positioning), and whether each scan was done. A stall
timeout must stay well above that for the scans that complete.

    .venv/bin/python bench/bench_point_dwell.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from octscan.config import load_config
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan


def longest_dwell_steps(k: np.ndarray) -> int:
    """The longest run of equal k (steps aimed at one point)."""
    edges = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1, [len(k)]])
    return int(np.diff(edges).max())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    rows = []
    for psi in (0, 33, 62, 84):
        for seed in range(args.seeds):
            sc = build_scenario(load_config(None, [f"sim.normal_noise_cone_deg={psi}",
                                                   f"sim.seed={seed}"]))  # fmt: skip
            result = run_scan(sc)
            k = np.asarray(result.timeline["k"])[sc.config.control.initial_positioning_steps :]
            rows.append({"psi_deg": psi, "seed": seed, "done": result.done,
                         "longest_dwell_steps": longest_dwell_steps(k)})  # fmt: skip
    worst = max(r["longest_dwell_steps"] for r in rows)
    config = load_config(None)
    timeout_steps = config.control.stall_timeout_s / config.twin.control_period_s
    print(json.dumps({"runs": len(rows), "all_done": all(r["done"] for r in rows),
                      "longest_dwell_steps": worst, "stall_timeout_steps": timeout_steps,
                      "margin": timeout_steps / worst, "rows": rows}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
