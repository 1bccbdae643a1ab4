"""Faults during a scan and the service's defined reaction, each kept in the scan's recording.

A QP without a solution and a non-finite value: zero motion, the scan in fault with the reason,
the recording closed with the fault as its last event.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from octscan.controller.recording import read_recording

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


def _running_stepper(service: dict[str, Any], steps: int = 20) -> tuple[str, Any]:
    client, runtime = service["client"], service["runtime"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 20
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < steps:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return scan_id, runtime.scan(scan_id).stepper


def _recording(service: dict[str, Any], scan_id: str) -> Path:
    """An ended scan's recording, once closed (just after the scan's end is said)."""
    scan = service["runtime"].scan(scan_id)
    assert scan.files_ready is not None and scan.files_ready.wait(60), "recording never closed"
    return Path(scan.directory / "scan.mcap")


def _end_event(service: dict[str, Any], scan_id: str) -> dict[str, Any]:
    path = _recording(service, scan_id)
    events = [m.json() for m in read_recording(path) if m.topic == "/events"]
    return dict(events[-1])


def _failing_qp(stepper: Any, fail: Any) -> list[np.ndarray]:
    """The stepper's QP made to fail at the steps where ``fail()`` says so; the commanded q
    before each failed step."""
    solver = stepper.controller.solver
    solve = solver.solve
    held: list[np.ndarray] = []

    def failing(problem: Any) -> Any:
        out = solve(problem)
        if not fail():
            return out
        held.append(stepper.q_cmd.copy())  # where the robot is told to be before it
        return replace(out, dq=np.zeros_like(out.dq), source="hold", osqp_status="max_iter_reached")

    solver.solve = failing
    return held


def test_a_qp_without_solution_stops_the_scan_with_zero_motion(service):
    scan_id, stepper = _running_stepper(service)
    held = _failing_qp(stepper, lambda: True)
    # Its final state (the recording's end below waits for the files): a busy host's report
    # worker once took over 10 s to write them.
    final = service["wait"](service["client"], scan_id, 60.0, files=False)
    n = service["config"].control.qp_hold_fault_steps
    assert final["state"] == "fault"
    assert final["reason"] == f"QP not solved (osqp: max_iter_reached): zero motion for {n} steps"
    assert len(held) == n  # control.qp_hold_fault_steps failed QPs in a row end the scan
    assert np.allclose(stepper.q_cmd, held[0], atol=1e-12)  # nothing moved on them
    end = _end_event(service, scan_id)
    assert end["kind"] == "end" and end["state"] == "fault" and "QP not solved" in end["reason"]


def test_a_qp_that_fails_now_and_then_holds_those_steps_and_the_scan_goes_on(service):
    client = service["client"]
    scan_id, stepper = _running_stepper(service)
    n = service["config"].control.qp_hold_fault_steps
    calls = iter(range(10**9))
    # One failed step in every n + 3 for 60 steps: never n in a row.
    held = _failing_qp(stepper, lambda: (i := next(calls)) < 60 and i % (n + 3) == 0)
    deadline = time.monotonic() + 30
    while len(held) < 60 // (n + 3):
        assert time.monotonic() < deadline and client.get(f"/api/scans/{scan_id}").json()[
            "state"
        ] in ("positioning", "tracking"), client.get(f"/api/scans/{scan_id}").json()
        time.sleep(0.05)
    s = client.get(f"/api/scans/{scan_id}").json()
    assert s["state"] in ("positioning", "tracking", "done"), s
    texts = [e["text"] for e in client.get("/api/events?since=0").json()]
    assert any("QP not solved (osqp: max_iter_reached)" in t and "holding" in t for t in texts)
    client.post("/api/scan/abort")
    service["wait"](client, scan_id, 20.0)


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


def test_sequence_gaps_from_the_source_are_counted_and_written_as_events(service):
    runtime, client = service["runtime"], service["client"]

    class Fake:
        MSG = "Heartbeat"

        def __init__(self, seq: int) -> None:
            self.header = type("H", (), {"seq": seq, "stamp_ns": 0})()

    for seq in (10, 11, 14, 15, 3):  # 12 and 13 lost; then the source restarted
        runtime._tap("test/stream", Fake(seq), b"")
    assert runtime.seq_gaps["test/stream"] == 2
    texts = [e["text"] for e in client.get("/api/events").json()]
    assert "test/stream: 2 message(s) missing (seq 11 -> 14)" in texts


def test_a_real_time_scan_loses_no_b_scan(service):
    client, runtime = service["client"], service["runtime"]
    before = runtime.seq_gaps.get("oct/bscan", 0)
    assert client.post("/api/path", json={"preset": "circle"}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 30
    while (s := client.get(f"/api/scans/{scan_id}").json())["steps"] < 150:  # 3 s at 50 Hz
        assert s["state"] not in ("aborted", "fault") and time.monotonic() < deadline, s
        if s["state"] == "done":
            break
        time.sleep(0.1)
    client.post("/api/scan/abort")
    assert service["wait"](client, scan_id)["steps"] >= 150
    assert runtime.seq_gaps.get("oct/bscan", 0) == before
    assert client.get("/api/streams").json()["oct/bscan"]["seq_gaps"] == before


def test_a_full_disk_stops_the_scan_holds_and_raises_an_alarm(service, monkeypatch):
    import os
    import threading

    from octscan.controller import recording

    client = service["client"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 20
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < 10:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        if threading.current_thread().name == "octscan-recorder":
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(recording.os, "fsync", fsync)
    final = service["wait"](client, scan_id, 10.0)
    assert final["state"] == "fault" and "No space left" in final["reason"], final
    alarms = [e for e in client.get("/api/events").json() if e["kind"] == "alarm"]
    assert alarms and "recording failed" in alarms[-1]["text"]
    runtime = service["runtime"]
    deadline = time.monotonic() + 2.0  # no command after the fault: the bridge holds the robot
    while (st := runtime.client.status.latest()) is None or st.state != st.STATE_HOLDING:
        assert time.monotonic() < deadline, st
        time.sleep(0.02)
    monkeypatch.undo()
    # What was synced before the failure reads back; the service takes the next scan.
    path = _recording(service, scan_id)
    assert any(m.topic == "/telemetry" for m in read_recording(path))
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    next_id = client.post("/api/scan/start").json()["id"]
    client.post("/api/scan/abort")
    assert service["wait"](client, next_id)["state"] in ("aborted", "done")


def test_a_marker_lost_beyond_five_frames_holds_the_scan_until_resumed(service):
    client, runtime = service["client"], service["runtime"]
    scan_id, stepper = _running_stepper(service, steps=5)
    scan = runtime.scan(scan_id)
    limit = service["config"].service.markers_lost_hold_frames
    assert limit == 5
    # Images mode's per-step counts (issue 4's tracker): within the limit nothing happens...
    runtime._hold_if_markers_lost(scan, {"marker0_frames_lost": 5.0, "marker1_frames_lost": 0.0})
    assert not scan.pause_requested
    # ... beyond it the scan holds, says why, and waits for the operator.
    runtime._hold_if_markers_lost(scan, {"marker0_frames_lost": 6.0, "marker1_frames_lost": 0.0})
    deadline = time.monotonic() + 5
    while client.get(f"/api/scans/{scan_id}").json()["state"] != "paused":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    k = client.get(f"/api/scans/{scan_id}").json()["k"]
    time.sleep(0.3)
    assert client.get(f"/api/scans/{scan_id}").json()["k"] == k  # held
    texts = [e["text"] for e in client.get("/api/events").json()]
    assert any("a marker lost for 6 frames" in t for t in texts)
    # Model mode has no markers (NaN counts): never held for them.
    runtime._hold_if_markers_lost(scan, {"marker0_frames_lost": float("nan")})
    assert client.post("/api/scan/resume").status_code == 200
    while client.get(f"/api/scans/{scan_id}").json()["state"] == "paused":
        assert time.monotonic() < deadline + 5
        time.sleep(0.02)
    client.post("/api/scan/abort")
    assert service["wait"](client, scan_id)["state"] in ("aborted", "done")


def test_a_stale_oct_holds_the_robot_with_a_gap_event_after_two_periods(service):
    client, runtime, config = service["client"], service["runtime"], service["config"]
    scan_id, stepper = _running_stepper(service, steps=10)
    bscans = runtime.client.bscans
    real = bscans.wait_for_seq
    silent_until = time.monotonic() + 0.3  # 15 OCT periods without a B-scan
    sent: list[tuple[float, Any]] = []
    send = runtime.client.send_joint_command

    def late(seq: int, timeout_s: float, until: Any = None) -> Any:
        if time.monotonic() < silent_until:
            time.sleep(timeout_s)
            return None
        return real(seq, timeout_s, until)

    def recorded_send(x: Any, *a: Any, **k: Any) -> Any:
        sent.append((time.monotonic(), np.array(x, dtype=float)))
        return send(x, *a, **k)

    n_events = len(client.get("/api/events").json())
    bscans.wait_for_seq = late
    runtime.client.send_joint_command = recorded_send
    try:
        time.sleep(0.5)
    finally:
        bscans.wait_for_seq = real
        runtime.client.send_joint_command = send
    period_ms = 1e3 / config.twin.oct_rate_hz
    gaps = [e["text"] for e in client.get("/api/events").json()[n_events:] if e["kind"] == "gap"]
    assert gaps and gaps[0] == f"no B-scan for {2 * period_ms:.0f} ms: holding", gaps
    held = [x for t, x in sent if t < silent_until - 0.05]
    # One target re-sent while it waits, held (one per period, 12 quiet; 3 beside a busy loop).
    assert len(held) >= 2 and np.ptp(np.array(held), axis=0).max() < 1e-9, held
    # The OCT back, the scan goes on.
    steps = client.get(f"/api/scans/{scan_id}").json()["steps"]
    deadline = time.monotonic() + 5
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < steps + 10:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    client.post("/api/scan/abort")
    assert service["wait"](client, scan_id)["state"] in ("aborted", "done")
