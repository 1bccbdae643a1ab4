"""A live scan cut by its visibility rectangle completes: the lift-and-reconfigure off the loop.

The twin, a controller and the web runtime (the layout ``octscan demo`` runs). The paper's circle
with the rectangle's right edge at 480 px: eq. (20) holds the probe at the edge, the loop holds
the robot while a worker process searches for the other branch (scan/reconfigure_planner.py),
then plays the lift-and-reconfigure and Algorithm 1 resumes (docs/interpretations.md, "Lift and
reconfigure").
"""

from __future__ import annotations

import numpy as np

from octscan.controller.recording import read_recording
from twin_service import service_on_twin, wait_final

RIGHT_EDGE_480 = [40.0, 40.0, 480.0, 440.0]


def test_a_live_circle_cut_by_the_rectangle_completes_with_the_probe_inside(tmp_path) -> None:
    with service_on_twin(tmp_path / "scans") as (client, runtime, config):
        r = client.post(
            "/api/path", json={"preset": "circle", "visibility_rect_px": RIGHT_EDGE_480}
        )
        assert r.status_code == 200, r.text
        start = client.post("/api/scan/start")
        assert start.status_code == 200, start.text
        scan_id = start.json()["id"]
        final = wait_final(client, scan_id, timeout_s=180.0)
        assert final["state"] == "done", final
        metrics = client.get(f"/api/scans/{scan_id}/metrics").json()
        records = metrics["reconfigure_records"]
        print(f"\nlive cut circle: {metrics['steps']} steps, coverage inside "
              f"{metrics['path_coverage_inside']:.3f}, excursion "
              f"{metrics['visibility_excursion_px_max']:.3f} px, image error "
              f"{metrics['image_err_px_mean']:.2f} / {metrics['image_err_px_max']:.2f} px, "
              f"{len(records)} reconfiguration(s), searches "
              f"{[round(r['plan_ms']) for r in records]} ms")  # fmt: skip
        assert metrics["reconfigurations"] >= 1, metrics["stopped_by"]
        # Loosely: the live loop's tracking depends on the machine's load (0.961 measured beside
        # the test suite, docs/results.md; 0.884 on a CI run whose suite took 1631 s, where
        # others took 1016 s; 0.670 on a fresh clone's run beside a busy loop whose suite took
        # 1708 s, 2026-12-25); the claim is the reconfiguration, not the 0.99.
        assert metrics["path_coverage_inside"] >= 0.5
        # The live loop senses the twin's joint states, which lag its commands, and the joints
        # arrive one after another: eq. (20) holds the command's point and the configurations
        # passed through on the way (limits/visibility.py; 0.11-0.18 px measured, 1.5-2.2 px
        # before). The bound, 1 px.
        assert metrics["visibility_excursion_px_max"] <= 1.0
        assert metrics["joint_limit_violations"] == 0
        # The robot was held (the same q commanded) while the worker searched.
        directory = runtime.scan(scan_id).directory
        commands = [m.json()["q"] for m in read_recording(directory / "scan.mcap")
                    if m.topic == "/cmd/joints"]  # fmt: skip
        assert len(commands) > metrics["steps"] // 2
        steps = np.abs(np.diff(np.asarray(commands), axis=0)).max(axis=1)
        assert np.sum(steps == 0.0) >= 1
