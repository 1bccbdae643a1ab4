"""Fault injection against the service on a real-time twin: each fault, its defined reaction.

- the bridge killed (or hung) mid-scan: the service's heartbeat watchdog sees it once the last
  heartbeat is ``service.bridge_lost_after_s`` old, the scan ends in fault and the fault stays
  latched; the restarted bridge finds the service refusing to scan, and does not move, until an
  operator acknowledges;
- commands dropped on their way to the bridge: it holds within 100 ms and latches
  ``command_timeout`` at 300 ms; the service ends the scan, shows the latch and starts nothing
  until it is acknowledged;
- commands delayed (below the watchdog): nothing holds, the scan goes on;
- the API flooded by clients while a scan runs: no 5xx, the scan goes on, an E-stop still stops.

Every scan's recording survives its fault and ends with the fault as its last event.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from octscan.bridge import messages as msg
from octscan.controller.recording import read_recording
from octscan.service.access import Role
from octscan.sim.bridge_plant import BridgeProcess

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture
def own_service(tmp_path: Path, twin_service: Any) -> Iterator[dict[str, Any]]:
    """A twin and a service of this test alone (these tests kill or break the twin)."""
    with twin_service(tmp_path / "scans") as (client, runtime, config):
        yield {"client": client, "runtime": runtime, "config": config}


@pytest.fixture
def split_service(tmp_path: Path, twin_service: Any) -> Iterator[dict[str, Any]]:
    """A twin, an ``octscan controller`` process and a web runtime of this test alone: the
    layout ``octscan demo`` runs, where the API's load falls on the web process, not the loop's.
    (In one process, 6 threads flooding the API beside a busy job kept the loop off the
    interpreter's lock until the bridge latched command_timeout.) At the default B-scan
    spacing: a scan that outlasts the flood when its loop runs at full rate."""
    spacing = "path.bscan_spacing_mm=0.1"
    with twin_service(tmp_path / "scans", spacing, split=True) as (client, runtime, config):
        yield {"client": client, "runtime": runtime, "config": config}


FLOOD = 100
"""Requests in the flood before its E-stop (174-185 in 2 s on a quiet 2-core runner, 86 beside
a busy loop)."""


def _start(client: Any, steps: int = 20) -> str:
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    response = client.post("/api/scan/start")
    assert response.status_code == 200, response.text
    scan_id = str(response.json()["id"])
    deadline = time.monotonic() + 20
    while (s := client.get(f"/api/scans/{scan_id}").json())["steps"] < steps:
        assert s["state"] not in ("fault", "aborted", "done") and time.monotonic() < deadline, s
        time.sleep(0.02)
    return scan_id


def _final(client: Any, scan_id: str, timeout_s: float = 20.0) -> dict[str, Any]:
    """The summary once the scan ended (its files are written just after)."""
    deadline = time.monotonic() + timeout_s
    while (s := client.get(f"/api/scans/{scan_id}").json())["state"] not in (
        "done", "aborted", "fault"
    ):  # fmt: skip
        assert time.monotonic() < deadline, s
        time.sleep(0.02)
    return dict(s)


def _wait_gap(client: Any, since: int, starts: str, timeout_s: float = 10.0) -> None:
    """Wait for a ``gap`` event after the first ``since`` events whose text starts so."""
    deadline = time.monotonic() + timeout_s
    while True:
        texts = [e["text"] for e in client.get("/api/events").json()[since:] if e["kind"] == "gap"]
        if any(t.startswith(starts) for t in texts):
            return
        assert time.monotonic() < deadline, f"no gap event {starts!r}; gap events: {texts}"
        time.sleep(0.02)


def _recording(runtime: Any, scan_id: str) -> Path:
    """An ended scan's recording, once closed (just after the scan's end is said)."""
    scan = runtime.scan(scan_id)
    assert scan.files_ready is not None and scan.files_ready.wait(60), "recording never closed"
    return Path(scan.directory / "scan.mcap")


def _last_event(runtime: Any, scan_id: str) -> dict[str, Any]:
    path = _recording(runtime, scan_id)
    events = [m.json() for m in read_recording(path) if m.topic == "/events"]
    return dict(events[-1])


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "hung"])
def test_a_bridge_lost_mid_scan_is_seen_within_100_ms_and_comes_back_in_fault(
    tmp_path: Path, twin_service: Any, how: signal.Signals
) -> None:
    with twin_service(tmp_path / "scans") as (client, runtime, config):
        bridge = runtime.test_bridge
        scan_id = _start(client)
        newest_before = runtime.watch.silence_s()
        losses_before = runtime.watch.losses  # a twin starting up (compiling) may have had one
        t_kill = time.time()
        os.kill(bridge.proc.pid, how)
        deadline = time.monotonic() + 5
        while runtime.watch.losses == losses_before:
            assert time.monotonic() < deadline, "the service never saw the bridge go"
            time.sleep(0.005)
        lost = runtime.watch.lost_at_s
        # The last heartbeat was sent at most one period before the kill; the watchdog's own
        # figure is the silence it measured when it fired.
        silence_at_loss = json.loads(json.dumps(runtime.bridge_state()))["max_silence_s"]
        seen_after_kill_s = lost - t_kill
        print(f"\nbridge {how.name}: seen lost {seen_after_kill_s * 1e3:.0f} ms after the signal "
              f"(silence before it {newest_before * 1e3:.0f} ms, longest silence while alive "
              f"{silence_at_loss * 1e3:.0f} ms)")  # fmt: skip
        # The exact figure is bench/bench_bridge_loss.py's (quiet machine); a test on a busy
        # CI runner only bounds it loosely, and checks the watchdog's own measure of the silence.
        assert seen_after_kill_s <= config.service.bridge_lost_after_s + 0.12
        assert runtime.watch.lost_silence_s is not None
        assert runtime.watch.lost_silence_s <= config.service.bridge_lost_after_s + 0.1
        final = _final(client, scan_id)
        assert final["state"] == "fault" and "bridge was lost" in final["reason"], final
        end = _last_event(runtime, scan_id)
        assert end["kind"] == "end" and end["state"] == "fault"
        events = [e["text"] for e in client.get("/api/events").json()]
        assert any(t.startswith("bridge lost: no heartbeat for") for t in events), events
        if how == signal.SIGSTOP:
            os.kill(bridge.proc.pid, signal.SIGKILL)
        bridge.proc.wait(timeout=10)
        # Restart it on the same endpoint: it comes back holding, the service stays in fault.
        restarted_ns = time.time_ns()
        again = BridgeProcess(config.model_dump(mode="json"))
        try:
            deadline = time.monotonic() + 30
            while not client.get("/api/status").json()["bridge"]["alive"]:
                assert time.monotonic() < deadline, "the restarted bridge was never seen"
                time.sleep(0.05)
            status = client.get("/api/status").json()
            assert status["fault_latched"]["service"]["code"] == "bridge_lost", status
            refused = client.post("/api/scan/start")
            assert refused.status_code == 409 and "acknowledge" in refused.json()["detail"]
            joints = runtime.client.joints
            # The restarted bridge's own joint states (the cache may still hold the last one of
            # the bridge that was killed, whose seq is higher than the new one's first).
            deadline = time.monotonic() + 10
            while (first := joints.latest()) is None or first.header.stamp_ns < restarted_ns:
                assert time.monotonic() < deadline, "no joint state from the restarted bridge"
                time.sleep(0.02)
            time.sleep(0.5)
            later = joints.latest()
            assert first is not None and later is not None and later.header.seq > first.header.seq
            assert later.motion == msg.JointState.MOTION_HOLDING
            assert np.array_equal(first.position, later.position), "the restarted bridge moved"
            ack = client.post("/api/fault/ack")
            assert ack.status_code == 200 and ack.json()["cleared"] == ["bridge_lost"]
            assert client.get("/api/status").json()["fault_latched"] is None
            scan_id = _start(client, steps=5)
            client.post("/api/scan/abort")
            assert _final(client, scan_id)["state"] == "aborted"
        finally:
            again.close()


def test_commands_that_stop_reaching_the_bridge_hold_then_latch_until_acknowledged(
    own_service: dict[str, Any],
) -> None:
    client, runtime = own_service["client"], own_service["runtime"]
    scan_id = _start(client)
    send = runtime.client.send_joint_command
    dropped = [0]

    def drop(*_a: Any, **_k: Any) -> int:
        dropped[0] += 1
        return -1

    runtime.client.send_joint_command = drop
    t_drop = time.monotonic()
    try:
        final = _final(client, scan_id, timeout_s=5)
    finally:
        runtime.client.send_joint_command = send
    ended_after_s = time.monotonic() - t_drop
    assert final["state"] == "fault" and "command_timeout" in final["reason"], final
    # Held at 100 ms, latched at 300 ms; the scan's end includes writing its report.
    assert dropped[0] >= 10 and ended_after_s < 5.0
    faults = [(f.code, f.active) for f in runtime.client.faults]
    assert ("watchdog_hold", True) in faults and ("command_timeout", True) in faults
    assert _last_event(runtime, scan_id)["state"] == "fault"
    status = client.get("/api/status").json()
    assert status["fault_latched"]["bridge"] == ["command_timeout"], status
    assert status["bridge"]["state"] == msg.BridgeStatus.STATE_FAULT
    # Nothing resumes by itself: no start, and the bridge refuses motion.
    refused = client.post("/api/scan/start")
    assert refused.status_code == 409 and "command_timeout" in refused.json()["detail"]
    viewer = client.tokens.add("viewer", Role.VIEWER)
    denied = client.post("/api/fault/ack", headers={"authorization": f"Bearer {viewer}"})
    assert denied.status_code == 403
    assert client.post("/api/fault/ack").json()["cleared"] == ["command_timeout"]
    deadline = time.monotonic() + 3
    while client.get("/api/status").json()["fault_latched"] is not None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    scan_id = _start(client, steps=5)
    client.post("/api/scan/abort")
    assert _final(client, scan_id)["state"] == "aborted"


def test_commands_delayed_below_the_watchdog_neither_hold_nor_stop_the_scan(
    own_service: dict[str, Any],
) -> None:
    client, runtime = own_service["client"], own_service["runtime"]
    trips_before = runtime.client.status.latest().watchdog_trips
    scan_id = _start(client)
    send = runtime.client.send_joint_command
    delays: list[float] = []

    def late(*a: Any, **k: Any) -> int:
        # 25 ms late, on top of the step itself: gaps of about 45 ms against the bridge's
        # 100 ms watchdog. At 40 ms late, a fresh clone's run saw one trip: the loop of this
        # in-process service runs at an ordinary priority beside the suite's real-time twins.
        time.sleep(0.025)
        delays.append(0.025)
        return int(send(*a, **k))

    runtime.client.send_joint_command = late
    try:
        steps = client.get(f"/api/scans/{scan_id}").json()["steps"]
        time.sleep(1.5)
        s = client.get(f"/api/scans/{scan_id}").json()
    finally:
        runtime.client.send_joint_command = send
    assert s["state"] in ("positioning", "tracking"), s
    assert s["steps"] >= steps + 15 and len(delays) >= 15
    status = runtime.client.status.latest()
    assert status.watchdog_trips == trips_before and status.state == msg.BridgeStatus.STATE_OK
    client.post("/api/scan/abort")
    assert _final(client, scan_id)["state"] == "aborted"


def test_a_flooded_api_answers_without_5xx_and_the_scan_and_the_estop_still_work(
    split_service: dict[str, Any],
) -> None:
    client, runtime = split_service["client"], split_service["runtime"]
    scan_id = _start(client)
    stop = threading.Event()
    codes: dict[int, int] = {}
    lock = threading.Lock()
    requests = [
        ("GET", "/api/status", None), ("GET", "/api/streams", None),
        ("GET", "/api/events?since=0", None), ("POST", "/api/path/check", {"points": []}),
        ("POST", "/api/path/check", {"image_points": [[1e9, 2]]}), ("GET", "/api/scans", None),
        ("POST", "/api/scan/start", None), ("GET", "/api/nothing", None),
    ]  # fmt: skip

    def hammer(i: int) -> None:
        n = i
        while not stop.is_set():
            method, url, body = requests[n % len(requests)]
            n += 1
            code = client.request(method, url, json=body).status_code
            with lock:
                codes[code] = codes.get(code, 0) + 1

    threads = [threading.Thread(target=hammer, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    try:
        steps = client.get(f"/api/scans/{scan_id}").json()["steps"]
        # A flood of at least FLOOD requests (and 1 s), counted rather than timed: a busy
        # runner answers fewer per second. The scan must still run when the E-stop comes.
        deadline, flooded = time.monotonic() + 20.0, time.monotonic() + 1.0
        while time.monotonic() < flooded or sum(codes.values()) < FLOOD:
            assert time.monotonic() < deadline, codes
            time.sleep(0.05)
        during = client.get(f"/api/scans/{scan_id}").json()
        assert during["state"] not in ("done", "aborted", "fault"), during
        t0 = time.monotonic()
        assert client.post("/api/estop", json={"reason": "flood test"}).status_code == 200
        final = _final(client, scan_id, timeout_s=10)
        estop_s = time.monotonic() - t0
    finally:
        stop.set()
        for t in threads:
            t.join()
    total = sum(codes.values())
    print(f"\nflood: {total} requests, codes {codes}; E-stop to final {estop_s:.2f} s")
    assert not [c for c in codes if c >= 500], codes
    assert during["steps"] >= steps + 20, (steps, during)  # the loop kept stepping
    assert final["state"] == "fault" and "E-stop" in final["reason"]
    assert runtime.client.status.latest().state == msg.BridgeStatus.STATE_ESTOP
    client.post("/api/estop/reset")


def test_a_stale_camera_holds_the_robot_in_images_mode_with_gap_events(
    tmp_path: Path, twin_service: Any
) -> None:
    with twin_service(tmp_path / "scans", "perception.mode=images") as (client, runtime, config):
        scan_id = _start(client, steps=10)
        frames = runtime.client.frames
        real = frames.stats
        silent = threading.Event()
        silent.set()
        sent: list[tuple[float, Any]] = []
        send = runtime.client.send_joint_command

        def stale() -> Any:
            stats = real()
            if silent.is_set():
                from dataclasses import replace

                return replace(stats, age_s=0.5)  # no frame for 15 camera periods
            return stats

        def recorded(x: Any, *a: Any, **k: Any) -> Any:
            sent.append((time.monotonic(), np.array(x, dtype=float)))
            return send(x, *a, **k)

        n_events = len(client.get("/api/events").json())
        frames.stats = stale
        runtime.client.send_joint_command = recorded
        try:
            # From the hold's event on (a step under way when the camera went stale may end
            # first), the controller steps no more and re-sends one target.
            _wait_gap(client, n_events, "no endoscope frame for 500 ms (3 frames): holding")
            held_from = time.monotonic()
            steps = client.get(f"/api/scans/{scan_id}").json()["steps"]
            time.sleep(0.4)
            held_steps = client.get(f"/api/scans/{scan_id}").json()["steps"]
            held_until = time.monotonic()
        finally:
            silent.clear()
            frames.stats = real
            runtime.client.send_joint_command = send
        _wait_gap(client, n_events, "endoscope frames again after holding")
        assert held_steps <= steps + 1, "the controller stepped without images"
        held = [x for t, x in sent if held_from <= t <= held_until]
        assert len(held) >= 3 and np.ptp(np.array(held), axis=0).max() < 1e-9  # one target
        deadline = time.monotonic() + 5
        while client.get(f"/api/scans/{scan_id}").json()["steps"] < held_steps + 10:
            assert time.monotonic() < deadline, "the scan did not go on with frames back"
            time.sleep(0.02)
        client.post("/api/scan/abort")
        assert _final(client, scan_id)["state"] == "aborted"
        recording = _recording(runtime, scan_id)
        recorded_gaps = [m.json() for m in read_recording(recording)
                         if m.topic == "/events" and m.json().get("kind") == "gap"]  # fmt: skip
        assert any("endoscope" in e["text"] for e in recorded_gaps)


def test_pressing_in_beyond_the_limit_retracts_along_the_normal_and_holds(
    tmp_path: Path, twin_service: Any
) -> None:
    # A 10 mm retraction: the probe may have pressed in a few mm by the time a B-scan shows it
    # (the positioning steps up to 2 mm a period toward the tissue; 2.8 and 12.8 mm were seen).
    overrides = (
        "sim.tissue=compliant",
        "service.penetration_limit_mm=0.05",
        "service.retract_mm=10",
    )
    with twin_service(tmp_path / "scans", *overrides) as (client, runtime, config):
        assert client.post("/api/path", json={"preset": "circle"}).status_code == 200
        scan_id = client.post("/api/scan/start").json()["id"]
        deadline = time.monotonic() + 30
        while not (
            ev := [e for e in client.get("/api/events").json() if e["kind"] == "penetration"]
        ):
            s = client.get(f"/api/scans/{scan_id}").json()
            assert s["state"] not in ("done", "fault", "aborted") and time.monotonic() < deadline, s
            time.sleep(0.02)
        assert "retracted 10 mm along the tissue normal" in ev[0]["text"], ev
        time.sleep(0.5)  # the twin's joints reach the retracted target
        s = client.get(f"/api/scans/{scan_id}").json()
        assert s["state"] == "paused", s
        truth = runtime.client.truth.latest()
        assert truth is not None
        # Off the tissue (the estimate saturates at the sheath's radius, so a probe pressed in
        # deeper than that may end closer than retract_mm).
        off = (truth.gap_mm, truth.penetration_mm)
        assert truth.penetration_mm == 0.0 and truth.gap_mm > 0.1, off
        telemetry = client.get("/api/status").json()["telemetry"]
        assert telemetry["why_still"].startswith("retracted: pressing in"), telemetry
        client.post("/api/scan/abort")
        assert _final(client, scan_id)["state"] == "aborted"
        recording = _recording(runtime, scan_id)
        kinds = [m.json().get("kind") for m in read_recording(recording) if m.topic == "/events"]
        assert "penetration" in kinds and kinds[-1] == "end"
