"""``sim run --set sim.transport=bridge``: the core's scan through a bridge-sim process (issue 3).

In lock-step mode without model errors, the paper's circle through the twin over zenoh gives the
in-process simulation's metrics within 5 %, faster than real time.
"""

from __future__ import annotations

import math

import pytest

from octscan.config import load_config
from octscan.sim.metrics import scan_metrics
from octscan.sim.runner import run_scan
from octscan.sim.scenario import build_scenario

COMPARED = (
    "orientation_err_mean", "orientation_err_max", "image_err_px_mean", "image_err_px_max",
    "depth_err_mm_mean", "depth_err_mm_max", "err3d_mm_mean", "err3d_mm_max",
    "path_coverage", "contact_ratio", "steps", "tracking_steps",
)  # fmt: skip


@pytest.fixture(scope="module")
def both() -> tuple[dict, dict]:
    inprocess = scan_metrics(run_scan(build_scenario(load_config(None))))
    config = load_config(None, ["sim.transport=bridge", "twin.time_mode=lockstep"])
    bridged = scan_metrics(run_scan(build_scenario(config)))
    return inprocess, bridged


def test_circle_through_the_bridge_matches_the_in_process_scan(both) -> None:  # type: ignore[no-untyped-def]
    inprocess, bridged = both
    assert bridged["transport"] == "bridge" and bridged["done"]
    for key in COMPARED:
        a, b = inprocess[key], bridged[key]
        # 5 % of the value, with a floor for figures that are ~0 (orientation error at psi = 0).
        assert math.isclose(a, b, rel_tol=0.05, abs_tol=1e-3), f"{key}: {a} in process, {b} bridged"


def test_lockstep_runs_faster_than_real_time(both) -> None:  # type: ignore[no-untyped-def]
    _, bridged = both
    assert bridged["wall_time_s"] < bridged["simulated_time_s"], bridged
