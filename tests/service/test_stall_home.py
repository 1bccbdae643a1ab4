"""A stuck scan on the live twin ends stalled, and home is the way back.

A path drawn partly beyond the camera's range (q_x = -30 mm): the scan runs its reachable half,
then stays at the joint limit. The controller ends it ``stalled`` within
``control.stall_timeout_s`` + 1 s of its last progress on k, the reason naming the limit, and
``octscan scan --wait`` (a process of its own, through the Python client, over HTTP) prints its
progress and exits 1. ``octscan home`` then brings the robot back to q_initial (lift along m,
then the return, each command within ``robot.dq_max`` of the one before) and a fresh path from
there checks reachable. The tests of this module run in order, on one twin: each starts where
the one before left the robot.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn

from octscan.processes import free_loopback_port
from octscan.scan.stall import stall_steps
from octscan.service.access import Role
from octscan.service.app import create_app
from twin_service import POLYLINE, service_on_twin, wait_final, wait_until

OUT_OF_REACH_PX = [[320.0, 240.0], [100.0, 240.0]]
"""From the image centre to the left: its far half needs the camera beyond q_x = -30 mm."""
CLI = [sys.executable, "-m", "octscan"]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The twin, the controller in this process, and the app served over HTTP on loopback."""
    # A path check given time to decide every point on a busy machine.
    budget = "service.path_check_budget_s=30.0"
    with service_on_twin(tmp_path_factory.mktemp("scans"), budget) as (client, runtime, config):
        token = client.tokens.add("cli operator", Role.OPERATOR)
        app = create_app(client.web, tokens=client.tokens)
        port = free_loopback_port()
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                               log_level="warning"))  # fmt: skip
        thread = threading.Thread(target=server.run, name="test-http", daemon=True)
        thread.start()
        try:
            wait_until(lambda: server.started, 30.0)
            yield {"client": client, "runtime": runtime, "config": config, "token": token,
                   "url": f"http://127.0.0.1:{port}",
                   "dir": tmp_path_factory.mktemp("cli")}  # fmt: skip
        finally:
            server.should_exit = True
            thread.join(timeout=10.0)


def cli(live: dict[str, Any], *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, *args, "--server", live["url"], "--token", live["token"], "--takeover"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
    )  # fmt: skip


def retake(live: dict[str, Any]) -> None:
    """The test's client holds the lease again (the command line's took it, then let it go)."""
    assert live["client"].post("/api/lease", json={"takeover": True}).status_code == 200


def q_now(live: dict[str, Any]) -> np.ndarray:
    runtime = live["runtime"]
    return np.asarray(runtime.base.mapping.to_configuration(runtime.joints.latest()))


def check_from_here(live: dict[str, Any], points: list[list[float]]) -> dict[str, Any]:
    answer = live["client"].post("/api/path/check", json={"image_points": points})
    assert answer.status_code == 200, answer.text
    return dict(answer.json())


@pytest.fixture(scope="module")
def stalled(live: dict[str, Any]) -> dict[str, Any]:
    """``octscan scan --wait`` on the stuck path; the telemetry watched meanwhile."""
    path_file = Path(live["dir"]) / "stuck.json"
    path_file.write_text(json.dumps({"image_points": OUT_OF_REACH_PX}))
    check = check_from_here(live, OUT_OF_REACH_PX)
    proc = cli(live, "scan", "--path", str(path_file), "--wait")
    telemetry = live["runtime"].telemetry
    version, k_seen, k_changed_s, k_changed_step, scan_id = 0, None, None, None, None
    deadline = time.monotonic() + 120.0
    while proc.poll() is None and time.monotonic() < deadline:
        version, t = telemetry.wait_newer(version, 0.2)
        if t is None or not t.get("scan_id") or t.get("k") is None:
            continue
        scan_id = t["scan_id"]
        if t["k"] != k_seen:  # the first step published at a new k: when k advanced
            k_seen, k_changed_s, k_changed_step = t["k"], float(t["time_s"]), t.get("step")
    out, err = proc.communicate(timeout=60.0)
    retake(live)
    assert scan_id is not None, err
    final = wait_final(live["client"], scan_id)
    return {"check": check, "code": proc.returncode, "out": out, "err": err, "final": final,
            "k_last": k_seen, "k_changed_s": k_changed_s, "k_changed_step": k_changed_step,
            "scan_id": scan_id}  # fmt: skip


def test_a_stuck_path_ends_stalled_within_the_timeout_and_scan_wait_exits_1(
    live: dict[str, Any], stalled: dict[str, Any]
) -> None:
    # The check predicts where it sticks: a stretch held back by the camera's range.
    unreachable = [s for s in stalled["check"]["stretches"] if not s["reachable"]]
    assert unreachable and any("joint limit: q_x min" in s["reason"] for s in unreachable)
    final = stalled["final"]
    assert final["state"] == "stalled", final
    assert final["reason"].startswith("stalled: no progress for "), final
    # What held it back, in the check's words: the camera at its range (d at its own, maybe).
    assert "joint limit: " in final["reason"] and "q_x min" in final["reason"], final
    assert 0 < final["k"] < final["path_points"] - 1  # it scanned the reachable half first
    # Ended once both the timeout and its steps at the control period had passed since its last
    # progress on k (not before): within stall_timeout_s + 1 s, or, a loop slower than the
    # control rate on a busy machine, at its steps.
    config = live["config"]
    timeout_s = config.control.stall_timeout_s
    needed = stall_steps(timeout_s, config.twin.control_period_s)
    stuck_for_s = final["ended_at_s"] - stalled["k_changed_s"]
    stuck_steps = final["steps"] - stalled["k_changed_step"] - 1
    print(f"\nstalled at k = {final['k']}: ended {stuck_for_s:.2f} s, {stuck_steps} steps after "
          f"k last advanced (stall_timeout_s = {timeout_s:g}, {needed} steps)")  # fmt: skip
    assert timeout_s - 0.1 <= stuck_for_s
    assert stuck_for_s <= timeout_s + 1.0 or stuck_steps <= needed + 2
    # The command line: exit 1, progress on stderr while waiting, the metrics JSON last.
    assert stalled["code"] == 1, stalled["err"]
    prefix = f"octscan scan: {stalled['scan_id']} "
    progress = [line for line in stalled["err"].splitlines()
                if line.startswith(prefix) and " k " in line]  # fmt: skip
    assert len(progress) >= 2, stalled["err"]
    assert "Traceback" not in stalled["err"]
    metrics = json.loads(stalled["out"].strip().splitlines()[-1])
    assert metrics["state"] == "stalled" and not metrics["done"]
    assert metrics["stopped_by"] == final["reason"]
    wall_s = final["ended_at_s"] - final["started_at_s"]
    assert 0.5 * wall_s < metrics["wall_time_s"] <= wall_s + 0.1


def test_an_estop_stops_home_and_home_waits_for_the_reset(live: dict[str, Any]) -> None:
    client = live["client"]
    answer = client.post("/api/home")
    assert answer.status_code == 200, answer.text
    assert client.post("/api/estop", json={"reason": "test"}).status_code == 200
    home = wait_until(lambda: (h := client.get("/api/home").json())["state"]
                      in ("done", "stopped") and h, 10.0)  # fmt: skip
    assert home["state"] == "stopped" and home["reason"] == "E-stop engaged", home
    refused = client.post("/api/home")
    assert refused.status_code == 409 and "E-stop" in refused.json()["detail"]
    assert client.post("/api/estop/reset").status_code == 200
    wait_until(lambda: not client.get("/api/status").json()["estop_engaged"], 10.0)


def test_home_from_a_stalled_scans_pose_then_a_fresh_path_checks_reachable(
    live: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    runtime, config = live["runtime"], live["config"]
    q_initial = np.array(config.robot.q_initial)
    dq_max = np.array(config.robot.dq_max)
    start = q_now(live)
    assert start[3] < -20.0  # still at the stalled scan's pose: the camera out at its limit
    before = check_from_here(live, POLYLINE)["reachable_fraction"]
    sent: list[np.ndarray] = []
    send = runtime.client.send_joint_command

    def recording(x: Any) -> Any:
        sent.append(runtime.base.mapping.to_configuration(np.asarray(x, dtype=float)))
        return send(x)

    monkeypatch.setattr(runtime.client, "send_joint_command", recording)
    proc = cli(live, "home")
    out, err = proc.communicate(timeout=120.0)
    retake(live)
    assert proc.returncode == 0, err
    home = json.loads(out.strip().splitlines()[-1])
    assert home["state"] == "done", home
    # Every command within the per-step bound of the one before, from where the robot was.
    commands = np.array([np.asarray(home["q_start"]), *sent])
    steps = np.abs(np.diff(commands, axis=0))
    assert len(sent) >= home["steps"] > 10
    assert np.all(steps <= dq_max + 1e-6), steps.max(axis=0)
    # The lift first: d (the insertion) moved before the camera did.
    first_camera = int(np.argmax(np.any(steps[:, 3:] > 1e-9, axis=1)))
    assert np.any(steps[:first_camera, :3] > 1e-9)
    # At q_initial, as measured; and a path drawn from there is reachable all along.
    assert np.all(np.abs(q_now(live) - q_initial) <= 0.05 * dq_max + 1e-9), q_now(live)
    after = check_from_here(live, POLYLINE)
    print(f"\npolyline reachable from the stalled pose: {before:.2f}, after home: "
          f"{after['reachable_fraction']:.2f}; home took {home['steps']} steps, "
          f"{home['ended_at_s'] - home['started_at_s']:.2f} s")  # fmt: skip
    assert after["reachable_fraction"] == 1.0, after["stretches"]


def test_home_is_refused_while_a_scan_runs(live: dict[str, Any]) -> None:
    client = live["client"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan = client.post("/api/scan/start").json()
    try:
        refused = client.post("/api/home")
        assert refused.status_code == 409
        detail = refused.json()["detail"]
        assert detail == f"scan {scan['id']} is running: abort it before going home"
    finally:
        client.post("/api/scan/abort")
    assert wait_final(client, scan["id"], files=False)["state"] == "aborted"
