"""Kill the controller mid-scan: the twin holds by itself, the recording keeps all but the end.

A real-time ``bridge-sim``, an ``octscan controller`` and an ``octscan serve`` process; the scan
is started over HTTP and the controller (the process that commands the robot) is SIGKILLed while
the robot moves. This test only listens on the bus (no backend of its own, which would keep the
twin's backend-lost check quiet).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from octscan.bridge import keys
from octscan.bridge import messages as msg
from octscan.bridge.transport import SessionSettings, StreamCache, open_session
from octscan.client import ApiError, OctscanClient
from octscan.config import load_config
from octscan.controller.recording import read_recording
from octscan.service.access import Role, TokenStore
from octscan.sim.bridge_plant import BridgeProcess, free_loopback_port


def _wait_for_service(api: OctscanClient, service: subprocess.Popen, failure: str) -> None:
    """Until the service answers and sees its bridge (30 s), or it exits."""
    deadline = time.monotonic() + 30
    while True:
        try:
            api.wait_for_bridge(timeout_s=1.0)
            return
        except Exception:
            if time.monotonic() > deadline or service.poll() is not None:
                pytest.fail(f"{failure}: {service.stderr}")


def test_a_killed_controller_leaves_a_holding_robot_and_a_readable_recording(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    config = load_config(None, [f"bridge.endpoint={json.dumps(endpoint)}"])
    bridge = BridgeProcess(config.model_dump(mode="json"))
    port = free_loopback_port()
    scans = tmp_path / "scans"
    tokens = TokenStore(tmp_path / "tokens.json")
    token = tokens.add("kill test", Role.OPERATOR)
    common = [
        "--set", f"bridge.endpoint={json.dumps(endpoint)}",
        "--set", f"controller.endpoint={json.dumps(f'tcp/127.0.0.1:{free_loopback_port()}')}",
        "--set", f"controller.key_file={json.dumps(str(tmp_path / 'controller.key'))}",
        "--set", f"service.recordings_dir={json.dumps(str(scans))}",
    ]  # fmt: skip
    service = subprocess.Popen(
        [sys.executable, "-m", "octscan", "controller", *common],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    web = subprocess.Popen(
        [sys.executable, "-m", "octscan", "serve", "--port", str(port), *common,
         "--set", f"service.auth.tokens_file={json.dumps(str(tokens.path))}",
         "--set", "service.viser_port=0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    listener = open_session(SessionSettings(connect=(endpoint,)))
    faults: list[tuple[float, msg.Fault]] = []
    fault_stream = StreamCache(listener, "twin", keys.FAULT, msg.Fault,
                               lambda f: faults.append((time.time(), f)))  # fmt: skip
    joints = StreamCache(listener, "twin", keys.STATE_JOINTS, msg.JointState)
    try:
        api = OctscanClient(f"http://127.0.0.1:{port}", token=token)
        _wait_for_service(api, service, "the controller did not come up")
        api.take_control()
        api.set_path(preset="circle")
        scan_id = api.start()["id"]
        deadline = time.monotonic() + 20
        while api.scan(scan_id)["steps"] < 60:  # well into the scan: the robot is moving
            assert time.monotonic() < deadline, api.scan(scan_id)
            time.sleep(0.05)
        moving = joints.latest()
        assert moving is not None and moving.motion == msg.JointState.MOTION_FOLLOWING
        killed_at_ns = time.time_ns()
        os.kill(service.pid, signal.SIGKILL)
        service.wait(timeout=10)
        time.sleep(1.0)
        # The twin's own reaction: it holds (backend lost or its watchdog, 100 ms) by itself; the
        # fault's receipt here bounds when it happened, loosely (this machine may be loaded: the
        # 100 ms figure is bench/bench_bridge_loss.py's).
        holds = [(t, f) for t, f in faults if f.active and t * 1e9 >= killed_at_ns
                 and f.code in ("watchdog_hold", "backend_lost")]  # fmt: skip
        assert holds, [(f.code, f.active, (t * 1e9 - killed_at_ns) / 1e6) for t, f in faults]
        hold_after_s = (holds[0][0] * 1e9 - killed_at_ns) / 1e9
        print(f"\nthe twin held {hold_after_s * 1e3:.0f} ms after the kill ({holds[0][1].code})")
        assert hold_after_s <= 0.300
        assert joints.latest().motion != msg.JointState.MOTION_FOLLOWING
        # The recording: readable, and it reaches to within a second of the kill.
        recording = scans / scan_id / "scan.mcap"
        messages = list(read_recording(recording))
        assert messages, "nothing could be read back"
        last_ns = max(m.log_time_ns for m in messages)
        lost_s = (killed_at_ns - last_ns) / 1e9
        print(f"the recording reads back to {lost_s * 1e3:.0f} ms before the kill")
        assert lost_s <= 1.0
        topics = {m.topic for m in messages}
        assert {"/camera/frame", "/oct/bscan", "/state/joints", "/telemetry"} <= topics
        # 300 ms after the last command the twin latched: a controller that comes back finds the
        # robot stopped, and no scan starts until an operator acknowledges.
        latches = [t for t, f in faults if f.active and f.code == "command_timeout"]
        assert latches, [f.code for _, f in faults]
        latch_after_s = latches[0] - killed_at_ns / 1e9
        print(f"the twin latched command_timeout {latch_after_s * 1e3:.0f} ms after the kill")
        assert 0.25 <= latch_after_s <= 0.6
        assert joints.latest().motion == msg.JointState.MOTION_STOPPED
        service = subprocess.Popen(service.args, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True)  # fmt: skip
        _wait_for_service(api, service, "the controller did not come back")
        api.take_control()
        api.set_path(preset="circle")
        with pytest.raises(ApiError) as refused:
            api.start()
        assert refused.value.status_code == 409 and "command_timeout" in str(refused.value)
        # The twin's backend_lost goes once the new controller's heartbeat reaches it, which
        # may come after the service answers (seen once on a fresh clone: both latched).
        deadline = time.monotonic() + 10
        while (latched := api.status()["fault_latched"]) is not None and latched["bridge"] != [
            "command_timeout"
        ]:
            assert time.monotonic() < deadline, latched
            time.sleep(0.05)
        assert latched is not None and latched["bridge"] == ["command_timeout"], latched
        assert api.acknowledge_faults()["cleared"] == ["command_timeout"]
        deadline = time.monotonic() + 5
        while api.status()["fault_latched"] is not None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        while joints.latest().motion != msg.JointState.MOTION_HOLDING:  # acknowledged: holding
            assert time.monotonic() < deadline, joints.latest()
            time.sleep(0.01)
        scan_id = api.start()["id"]
        deadline = time.monotonic() + 20
        while api.scan(scan_id)["steps"] < 5:
            assert time.monotonic() < deadline, api.scan(scan_id)
            time.sleep(0.05)
        api.abort()
    finally:
        fault_stream.close()
        joints.close()
        listener.close()
        for process in (service, web):
            if process.poll() is None:
                process.kill()
                process.wait()
        bridge.close()
