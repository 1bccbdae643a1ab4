"""Faults during a scan and the service's defined reaction, each kept in the scan's recording.

A QP without a solution and a non-finite value: zero motion, the scan in fault with the reason,
the recording closed with the fault as its last event.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from octscan.service.recording import read_recording

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture(scope="module")
def service(
    tmp_path_factory: pytest.TempPathFactory, twin_service: Any, scan_end: Any
) -> Iterator[dict[str, Any]]:
    with twin_service(tmp_path_factory.mktemp("scans")) as (client, runtime, config):
        yield {"client": client, "runtime": runtime, "config": config, "wait": scan_end}


def _running_stepper(service: dict[str, Any], steps: int = 20) -> tuple[str, Any]:
    client, runtime = service["client"], service["runtime"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 20
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < steps:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return scan_id, runtime.scan(scan_id).stepper


def _end_event(service: dict[str, Any], scan_id: str) -> dict[str, Any]:
    path = service["runtime"].scan(scan_id).directory / "scan.mcap"
    events = [m.json() for m in read_recording(path) if m.topic == "/events"]
    return dict(events[-1])


def test_a_qp_without_solution_stops_the_scan_with_zero_motion(service):
    scan_id, stepper = _running_stepper(service)
    solver = stepper.controller.solver
    solve = solver.solve
    held: list[np.ndarray] = []

    def failing(problem: Any) -> Any:
        out = solve(problem)
        hold = replace(out, dq=np.zeros_like(out.dq), source="hold", osqp_status="max_iter_reached")
        held.append(stepper.q_cmd.copy())  # where the robot is told to be before it
        return hold

    solver.solve = failing
    final = service["wait"](service["client"], scan_id, 10.0)
    assert final["state"] == "fault"
    assert final["reason"] == "QP not solved (osqp: max_iter_reached): zero motion"
    assert len(held) == 1  # the first failed QP ends the scan
    assert np.allclose(stepper.q_cmd, held[0], atol=1e-12)  # nothing moved on it
    end = _end_event(service, scan_id)
    assert end["kind"] == "end" and end["state"] == "fault" and "QP not solved" in end["reason"]


def test_a_non_finite_measurement_stops_the_scan_with_the_reason(service):
    scan_id, stepper = _running_stepper(service)
    sensing = stepper.sensing
    sense = sensing.sense

    def corrupt(q_cmd: Any, dq: Any) -> Any:
        sensed = sense(q_cmd, dq)
        return replace(sensed, s_px=np.array([np.nan, sensed.s_px[1]]))

    sensing.sense = corrupt
    final = service["wait"](service["client"], scan_id, 10.0)
    assert final["state"] == "fault"
    assert "finite" in final["reason"], final["reason"]
    end = _end_event(service, scan_id)
    assert end["state"] == "fault" and "finite" in end["reason"]
    # The next scan starts clean.
    client = service["client"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    client.post("/api/scan/abort")
    assert service["wait"](client, scan_id)["state"] in ("aborted", "done")
