"""``sim run --set sim.transport=bridge``: the core's scan through a bridge-sim process (issue 3).

In lock-step mode without model errors, the paper's circle through the twin over zenoh gives the
in-process simulation's metrics within 5 %, faster than real time — with the twin rendering every
endoscope frame and B-scan, which an observer here receives.
"""

from __future__ import annotations

import json
import math
import threading

import pytest

from octscan.bridge import keys
from octscan.bridge.transport import SessionSettings, open_session
from octscan.config import load_config
from octscan.scan.metrics import scan_metrics
from octscan.scan.scenario import build_scenario
from octscan.sim.bridge_plant import BridgeProcess, free_loopback_port
from octscan.sim.runner import run_scan

COMPARED = (
    "orientation_err_mean", "orientation_err_max", "image_err_px_mean", "image_err_px_max",
    "depth_err_mm_mean", "depth_err_mm_max", "err3d_mm_mean", "err3d_mm_max",
    "path_coverage", "contact_ratio", "steps", "tracking_steps",
)  # fmt: skip


@pytest.fixture(scope="module")
def both() -> tuple[dict, dict, dict[str, int]]:
    # The paper's setup: one step, one B-scan, per desired point (tests/conftest.py).
    paper = ["path.bscan_spacing_mm=1.0"]
    inprocess = scan_metrics(run_scan(build_scenario(load_config(None, paper))))
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    overrides = [*paper, f"bridge.endpoint={json.dumps(endpoint)}", "twin.time_mode=lockstep"]
    bridge = BridgeProcess(load_config(None, overrides).model_dump(mode="json"))
    observer = open_session(SessionSettings(connect=(endpoint,)))
    received = {"frames": 0, "bscans": 0}
    lock = threading.Lock()

    def count(name: str):  # type: ignore[no-untyped-def]
        def on_sample(_sample: object) -> None:
            with lock:
                received[name] += 1

        return on_sample

    heard = threading.Event()
    subs = [
        observer.declare_subscriber(keys.key("twin", keys.CAMERA_FRAME), count("frames")),
        observer.declare_subscriber(keys.key("twin", keys.OCT_BSCAN), count("bscans")),
        observer.declare_subscriber(
            keys.key("twin", keys.HEARTBEAT_BRIDGE), lambda _s: heard.set()
        ),
    ]
    try:
        # The observer must be connected before the scan starts, or its first frames are lost.
        assert heard.wait(30.0), "the observer never heard the bridge"
        connect = ["sim.transport=bridge", "sim.bridge_process=connect"]
        config = load_config(None, [*overrides, *connect])
        bridged = scan_metrics(run_scan(build_scenario(config)))
    finally:
        for s in subs:
            s.undeclare()
        observer.close()
        bridge.close()
    return inprocess, bridged, received


def test_circle_through_the_bridge_matches_the_in_process_scan(both) -> None:  # type: ignore[no-untyped-def]
    inprocess, bridged, _ = both
    assert bridged["transport"] == "bridge" and bridged["done"]
    for key in COMPARED:
        a, b = inprocess[key], bridged[key]
        # 5 % of the value, with a floor for figures that are ~0 (orientation error at psi = 0).
        assert math.isclose(a, b, rel_tol=0.05, abs_tol=1e-3), f"{key}: {a} in process, {b} bridged"


def test_lockstep_renders_every_image(both) -> None:  # type: ignore[no-untyped-def]
    # Its speed against real time is bench/bench_twin.py's figure, not a timed test: on a
    # busy 2-core runner this scan's wall time came within 5 % of its simulated time.
    _, bridged, received = both
    simulated_s = bridged["simulated_time_s"]
    # The startup step and the scan's steps: 30 frames and 50 B-scans per simulated second.
    assert received["frames"] >= math.floor(simulated_s * 30)
    assert received["bscans"] >= round(simulated_s * 50)
