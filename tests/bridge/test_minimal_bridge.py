"""A bridge written from shared/PROTOCOL.md alone (examples/minimal_bridge) works with octscan.

The example uses only the standard library and zenoh: its own CDR codec passes the vectors, and
octscan's backend client drives it like the twin (commands, E-stop, counters, presence).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import SessionSettings
from octscan.processes import free_loopback_port

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "minimal_bridge" / "bridge.py"
ROBOT = "lab_robot"


def test_the_example_bridge_passes_the_protocol_vectors() -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--selftest"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture
def example_bridge():  # type: ignore[no-untyped-def]
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    proc = subprocess.Popen(
        [sys.executable, str(EXAMPLE), "--endpoint", endpoint, "--robot", ROBOT],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    client = BridgeClient(SessionSettings(connect=(endpoint,)), robot=ROBOT, subscribe_images=False)
    try:
        client.wait_for_bridge(20.0)
        yield client
    finally:
        client.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _wait(predicate, timeout_s: float = 3.0):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError("condition not met in time")


def test_octscan_drives_a_bridge_written_from_the_protocol(example_bridge) -> None:  # type: ignore[no-untyped-def]
    client = example_bridge
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_HOLDING
    x0 = np.asarray(state.position)
    target = x0 + np.array([0.05, 0.0, 1.0, 0.0, 0.0])
    for _ in range(40):  # 0.8 s of commands at 50 Hz
        client.send_joint_command(target)
        time.sleep(0.02)
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_FOLLOWING
    np.testing.assert_allclose(state.position, target, atol=1e-6)
    # The watchdog holds once commands stop.
    _wait(lambda: (s := client.joints.latest()) and s.motion == msg.JointState.MOTION_HOLDING)
    # Bad input is counted by the bridge, and moves nothing.
    client.session.put(keys.key(ROBOT, keys.CMD_JOINTS), b"garbage")
    bad = msg.JointCommand(position=target + 1.0)
    bad.header.seq = 10_000
    bad.position[1] = float("nan")
    client.session.put(keys.key(ROBOT, keys.CMD_JOINTS), cdr.encode(bad))
    status = _wait(
        lambda: (s := client.status.latest()) and s.rejected_malformed >= 1
        and s.rejected_nonfinite >= 1 and s
    )  # fmt: skip
    assert status.commands_accepted == 40
    # E-stop: stop, refuse, reset.
    client.estop(True, "test")
    _wait(lambda: (s := client.status.latest()) and s.state == msg.BridgeStatus.STATE_ESTOP)
    client.send_joint_command(x0)
    _wait(lambda: (s := client.status.latest()) and s.rejected_estop == 1)
    state = client.joints.latest()
    assert state is not None and np.allclose(state.position, target, atol=1e-6)
    client.estop(False)
    _wait(lambda: (s := client.status.latest()) and s.state != msg.BridgeStatus.STATE_ESTOP)
    assert client.presence().alive
    assert client.stream_stats()["heartbeat/bridge"].rate_hz > 30


def test_the_example_bridge_latches_lost_commands_and_obeys_hold_and_ack() -> None:
    """Protocol minor 1 in the example, on its own clock: hold on purpose, latch, acknowledge."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("minimal_bridge", EXAMPLE)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)

    def command(seq: int, stamp_ns: int, x: list[float]) -> bytes:
        c = msg.JointCommand(position=np.array(x), velocity_limit=np.zeros(5))
        c.header = msg.Envelope(seq=seq, stamp_ns=stamp_ns)
        return cdr.encode(c)

    beat = cdr.encode(msg.Heartbeat(sender="backend", period_s=0.02))
    core = example.BridgeCore()
    core.on_backend_token(True)
    x = list(core.joints.position)
    now, dt = 0.0, 0.005

    def run(seconds: float) -> None:
        nonlocal now
        for _ in range(round(seconds / dt)):
            now += dt
            core.handle("heartbeat/backend", 1, beat, now)
            core.tick(now, dt)

    assert core.handle("cmd/joints", 1, command(0, 1, x), now) == ["commands_accepted"]
    run(0.29)
    assert core.state() == example.STATE_HOLDING  # held by the watchdog, not yet latched
    run(0.02)
    assert core.state() == example.STATE_FAULT and "command_timeout" in core.latched
    assert core.handle("cmd/joints", 1, command(1, 2, x), now) == ["rejected_estop"]
    core.handle("cmd/ack", 1, cdr.encode(msg.FaultAck(code="", operator="test")), now)
    assert core.state() == example.STATE_HOLDING and not core.latched
    # A Hold after commands: neither the watchdog nor the latch fires.
    assert core.handle("cmd/joints", 1, command(2, 3, x), now) == ["commands_accepted"]
    core.handle("cmd/hold", 1, cdr.encode(msg.Hold(reason="scan done")), now)
    trips = core.counters["watchdog_trips"]
    run(1.0)
    assert core.state() == example.STATE_HOLDING and not core.latched
    assert core.counters["watchdog_trips"] == trips
