"""The twin as a robot bridge: commands, robot-side safety, bad input, presence (issue 3).

Each test runs a twin and a backend client on their own free loopback port, scouting off.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import SessionSettings, open_session, session_settings
from octscan.twin.bridge_sim import BridgeSim

ROBOT = "twin"


def _position(client: BridgeClient) -> np.ndarray:
    state = client.joints.latest()
    assert state is not None
    return np.asarray(state.position)


def _wait_status(client: BridgeClient, ok, timeout_s: float = 3.0) -> msg.BridgeStatus:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = client.status.latest()
        if status is not None and ok(status):
            return status
        client.status.wait_for_next(0.2)
    raise AssertionError(f"status never satisfied the condition: {client.status.latest()}")


def test_command_is_reached_at_the_joint_speed_limits(lockstep) -> None:  # type: ignore[no-untyped-def]
    bridge, client = lockstep
    x0 = _position(client)
    speed = np.array(bridge.config.twin.joint_speed_max)
    target = x0 + np.array([0.1, 0.0, 5.0, 0.0, 0.0])
    seq = client.send_joint_command(target)
    client.sim_step(0.02, after_command_seq=seq)
    moved = _position(client) - x0
    assert moved[0] == pytest.approx(0.1)  # within one step's reach: reached
    assert moved[2] == pytest.approx(speed[2] * 0.02)  # 5 mm is further: moved at the limit
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_FOLLOWING
    assert state.last_command_seq == seq


def test_targets_beyond_the_joint_limits_are_clamped(lockstep) -> None:  # type: ignore[no-untyped-def]
    bridge, client = lockstep
    x0 = _position(client)
    target = x0.copy()
    target[2] = 1e6  # insertion far beyond its limit
    for _ in range(10):  # 0.5 s of commands: time enough to reach the limit at 120 mm/s
        seq = client.send_joint_command(target, velocity_limit=np.full(5, 1e6))
        client.sim_step(0.05, after_command_seq=seq)
    assert _position(client)[2] == pytest.approx(bridge.sim.servo.x_max[2])
    assert _wait_status(client, lambda s: s.clamped_to_limits == 10)


def test_watchdog_holds_within_100_ms_of_the_last_command(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    target = x0 + np.array([0.0, 0.0, 20.0, 0.0, 0.0])
    seq = client.send_joint_command(target, velocity_limit=np.array([0, 0, 10.0, 0, 0]))
    client.sim_step(0.02, after_command_seq=seq)
    client.sim_step(0.2)  # no command for 200 ms of simulated time
    held_at = _position(client)[2] - x0[2]
    # It moved 10 mm/s for at most 100 ms (+ one 2 ms joint period) after the command.
    assert 10.0 * 0.1 <= held_at <= 10.0 * 0.104
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_HOLDING
    client.sim_step(0.05)  # 270 ms since the command: held, not yet latched
    assert _position(client)[2] - x0[2] == pytest.approx(held_at)
    status = _wait_status(client, lambda s: s.watchdog_trips == 1)
    assert status.state == msg.BridgeStatus.STATE_HOLDING
    assert "watchdog_hold" in status.active_faults
    assert any(f.code == "watchdog_hold" and f.active for f in client.faults)


def test_commands_lost_for_300_ms_latch_a_fault_only_an_ack_clears(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    target = x0 + np.array([0.0, 0.0, 20.0, 0.0, 0.0])
    seq = client.send_joint_command(target, velocity_limit=np.array([0, 0, 10.0, 0, 0]))
    client.sim_step(0.02, after_command_seq=seq)
    client.sim_step(0.27)  # 290 ms without a command: held by the watchdog only
    status = _wait_status(client, lambda s: s.watchdog_trips == 1)
    assert status.state == msg.BridgeStatus.STATE_HOLDING
    client.sim_step(0.02)  # 310 ms: latched
    status = _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_FAULT)
    assert "command_timeout" in status.active_faults
    latched_at = _position(client)
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_STOPPED
    # No automatic resume: a new command is refused and nothing moves.
    seq = client.send_joint_command(target)
    client.sim_step(0.1, after_command_seq=seq)
    assert np.array_equal(_position(client), latched_at)
    status = _wait_status(client, lambda s: s.rejected_estop == 1)
    assert status.state == msg.BridgeStatus.STATE_FAULT
    client.acknowledge_faults("command_timeout", operator="test")
    status = _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_HOLDING)
    assert "command_timeout" not in status.active_faults
    deadline = time.monotonic() + 2.0
    while not (
        cleared := [f for f in client.faults if f.code == "command_timeout" and not f.active]
    ):
        assert time.monotonic() < deadline, "no fault event cleared command_timeout"
        time.sleep(0.01)
    assert "test" in cleared[-1].message
    client.sim_step(0.1)
    assert np.array_equal(_position(client), latched_at), "an acknowledgement alone moves nothing"
    seq = client.send_joint_command(target)
    client.sim_step(0.02, after_command_seq=seq)
    assert _position(client)[2] > latched_at[2]


def test_a_hold_ends_commanding_without_a_fault_or_a_latch(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    target = x0 + np.array([0.0, 0.0, 20.0, 0.0, 0.0])
    seq = client.send_joint_command(target, velocity_limit=np.array([0, 0, 10.0, 0, 0]))
    client.sim_step(0.02, after_command_seq=seq)
    # Following first: the status cache may still hold the HOLDING sent before any command, and
    # a HOLDING seen then would not mean the hold has arrived.
    _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_OK)
    client.hold("scan done")
    _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_HOLDING)
    held = _position(client)
    client.sim_step(1.0)  # far beyond the watchdog and the latch
    status = _wait_status(client, lambda s: s.sim_time_ns >= 1_000_000_000)
    assert status.state == msg.BridgeStatus.STATE_HOLDING
    assert status.watchdog_trips == 0 and not status.active_faults
    assert np.abs(_position(client) - held).max() < 0.05  # stopped at once (speed-limited decel)
    seq = client.send_joint_command(target)
    client.sim_step(0.02, after_command_seq=seq)
    assert _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_OK)


def test_estop_stops_and_refuses_motion_until_reset(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    target = x0 + np.array([0.0, 0.0, 20.0, 0.0, 0.0])
    seq = client.send_joint_command(target, velocity_limit=np.array([0, 0, 10.0, 0, 0]))
    client.sim_step(0.02, after_command_seq=seq)
    client.estop(True, "test")
    _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_ESTOP)
    stopped = _position(client)
    seq = client.send_joint_command(target)
    client.sim_step(0.1, after_command_seq=seq)
    assert np.array_equal(_position(client), stopped)
    state = client.joints.latest()
    assert state is not None and state.motion == msg.JointState.MOTION_STOPPED
    _wait_status(client, lambda s: s.rejected_estop == 1)
    client.estop(False)
    _wait_status(client, lambda s: s.state == msg.BridgeStatus.STATE_HOLDING)
    client.sim_step(0.1)
    assert np.array_equal(_position(client), stopped), "a reset alone must not move the robot"
    seq = client.send_joint_command(target)
    client.sim_step(0.02, after_command_seq=seq)
    assert _position(client)[2] > stopped[2]


def test_bad_commands_are_rejected_counted_and_never_move(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    session = client.session
    key = keys.key(ROBOT, keys.CMD_JOINTS)
    far = x0 + np.array([0.5, 1.0, 10.0, 1.0, 1.0])

    def raw(position: np.ndarray, version: int = 1, seq: int = 1000) -> bytes:
        m = msg.JointCommand(position=position)
        m.header.protocol_version = version
        m.header.seq = seq
        return cdr.encode(m)

    session.put(key, b"not a CDR payload")
    session.put(key, raw(far)[:-8])  # truncated
    with_nan = far.copy()
    with_nan[1] = float("nan")
    session.put(key, raw(with_nan))
    session.put(key, raw(np.array([far[0], np.inf, *far[2:]])))
    session.put(key, raw(far, version=2))
    session.put(keys.key(ROBOT, keys.CMD_JOINTS, version=2), raw(far))
    status = _wait_status(
        client,
        lambda s: (
            s.rejected_malformed >= 2 and s.rejected_nonfinite >= 2 and s.rejected_version >= 2
        ),
    )
    assert status.commands_accepted == 0
    for _ in range(5):
        client.sim_step(0.05)
    assert np.array_equal(_position(client), x0), "a rejected command moved the robot"
    # The bridge still works.
    seq = client.send_joint_command(x0 + np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
    client.sim_step(0.02, after_command_seq=seq)
    assert _position(client)[2] == pytest.approx(x0[2] + 1.0)


def test_stale_commands_are_rejected(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    x0 = _position(client)
    key = keys.key(ROBOT, keys.CMD_JOINTS)
    for seq, dz in ((10, 1.0), (9, 5.0)):  # the second is older than the first
        m = msg.JointCommand(position=x0 + np.array([0.0, 0.0, dz, 0.0, 0.0]))
        m.header.seq = seq
        m.header.stamp_ns = time.time_ns()
        client.session.put(key, cdr.encode(m))
    _wait_status(client, lambda s: s.rejected_stale == 1 and s.commands_accepted == 1)
    client.sim_step(0.1)
    assert _position(client)[2] == pytest.approx(x0[2] + 1.0)


def test_bad_step_requests_get_an_error_reply(lockstep) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep
    replies = list(
        client.session.get(keys.key(ROBOT, keys.SIM_STEP), payload=b"\x00\x01", timeout=2)
    )
    reply = cdr.decode(msg.SimStepReply, replies[0].ok.payload.to_bytes())
    assert not reply.ok and "malformed" in reply.error
    with pytest.raises(Exception, match="advance_ns"):
        client.sim_step(-1.0)


def test_client_sees_the_bridge_come_and_go(twin_config) -> None:  # type: ignore[no-untyped-def]
    config = twin_config("twin.time_mode=lockstep")
    client = BridgeClient(session_settings(config, "backend"), subscribe_images=False)
    try:
        assert not client.presence().alive
        bridge = BridgeSim(config)
        bridge.start()
        client.wait_for_bridge(10.0)
        assert client.presence().alive
        bridge.stop()
        deadline = time.monotonic() + 5.0
        while client.presence().alive and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not client.presence().alive
        bridge = BridgeSim(config)  # it comes back on the same endpoint
        bridge.start()
        client.wait_for_bridge(15.0)
        assert client.presence().changes == 3
        bridge.stop()
    finally:
        client.close()


COMMANDER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from octscan.bridge.client import BridgeClient
    from octscan.bridge.transport import SessionSettings
    client = BridgeClient(SessionSettings(connect=(sys.argv[1],)), subscribe_images=False)
    client.wait_for_bridge(20.0)
    x = np.asarray(client.joints.latest().position)
    speed = np.array([0.0, 0.0, 20.0, 0.0, 0.0])
    print("commanding", flush=True)
    ahead = np.array([0.0, 0.0, 5.0, 0.0, 0.0])
    while True:  # a backend mid-scan: a fresh target every 20 ms, insertion at 20 mm/s
        x = x + np.array([0.0, 0.0, 0.4, 0.0, 0.0])
        # The target runs 5 mm ahead: without a hold the joint would go on for 250 ms.
        client.send_joint_command(x + ahead, velocity_limit=speed)
        time.sleep(0.02)
    """
)


@pytest.mark.parametrize(
    ("how", "bound_s"),
    [
        # Killed: its zenoh link drops, its liveliness token vanishes at once.
        (signal.SIGKILL, 0.1),
        # Hung (stopped): its session stays open, so only the heartbeat timeout and the command
        # watchdog (100 ms after the last command, which came before the stop) can catch it; the
        # bound adds the 10 ms between joint states that the observer sees motion by.
        (signal.SIGSTOP, 0.12),
    ],
    ids=["killed", "hung"],
)
def test_losing_the_client_mid_scan_holds_the_twin_within_100_ms(twin_config, how, bound_s) -> None:  # type: ignore[no-untyped-def]
    config = twin_config()
    endpoint = config.bridge.endpoint
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    bridge = subprocess.Popen(
        [sys.executable, "-m", "octscan", "bridge-sim", "--endpoint", endpoint,
         "--set", "twin.camera_rate_hz=5", "--set", "twin.oct_rate_hz=5"],
        env=env, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    samples: list[tuple[float, float, int]] = []
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        state = cdr.decode(msg.JointState, sample.payload.to_bytes())
        with lock:
            samples.append((time.monotonic(), float(state.position[2]), state.motion))

    observer = open_session(SessionSettings(connect=(endpoint,)))
    observer.declare_subscriber(keys.key(ROBOT, keys.STATE_JOINTS), on_state)
    commander = subprocess.Popen(
        [sys.executable, "-c", COMMANDER, endpoint], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        assert commander.stdout is not None
        assert commander.stdout.readline().strip() == "commanding"
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # wait until the insertion moves
            with lock:
                if len(samples) > 20 and samples[-1][1] - samples[-20][1] > 0.5:
                    break
            time.sleep(0.05)
        else:
            raise AssertionError("the twin never moved")
        time.sleep(0.3)
        t_kill = time.monotonic()
        os.kill(commander.pid, how)
        time.sleep(0.6)
        with lock:
            after = [s for s in samples if s[0] >= t_kill]
            before = [s for s in samples if s[0] < t_kill]
        assert before[-1][2] == msg.JointState.MOTION_FOLLOWING
        moving_until = t_kill
        previous = before[-1][1]
        for t, z, _ in after:
            if abs(z - previous) > 1e-9:
                moving_until = t
            previous = z
        delay_s = moving_until - t_kill
        print(f"last motion {delay_s * 1e3:.1f} ms after the kill")  # shown with pytest -s
        assert delay_s <= bound_s, f"still moving {delay_s:.3f} s after the kill"
        # Held first (watchdog or backend lost), then latched 300 ms after the last command:
        # the backend that comes back finds a command_timeout to acknowledge.
        stopped = [m for _, _, m in after if m != msg.JointState.MOTION_FOLLOWING]
        assert stopped[0] == msg.JointState.MOTION_HOLDING
        assert after[-1][2] == msg.JointState.MOTION_STOPPED
        latched_at = next(t for t, _, m in after if m == msg.JointState.MOTION_STOPPED)
        assert 0.2 <= latched_at - t_kill <= 0.45
    finally:
        commander.kill()  # SIGKILL also ends a stopped process
        commander.wait()
        observer.close()
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(timeout=10)


def test_a_restarted_backend_is_obeyed_and_the_gone_one_held(lockstep) -> None:  # type: ignore[no-untyped-def]
    bridge, client = lockstep
    x0 = _position(client)
    for _ in range(3):
        seq = client.send_joint_command(x0 + np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
        client.sim_step(0.02, after_command_seq=seq)
    client.close()
    deadline = time.monotonic() + 5
    while bridge.sim.backend_alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert bridge.sim.holding and "backend_lost" in bridge.sim.active_faults
    # A new backend numbers its commands from 0 again: they are not stale.
    again = BridgeClient(session_settings(bridge.config, "backend"), subscribe_images=False)
    try:
        again.wait_for_bridge(10.0)
        seq = again.send_joint_command(x0 + np.array([0.0, 0.0, 2.0, 0.0, 0.0]))
        assert seq == 0
        again.sim_step(0.02, after_command_seq=seq)
        assert _position(again)[2] == pytest.approx(x0[2] + 2.0)
    finally:
        again.close()


def test_realtime_streams_come_at_their_rates_and_age_when_the_bridge_stops(twin_config) -> None:  # type: ignore[no-untyped-def]
    config = twin_config()
    bridge = BridgeSim(config)
    bridge.start()
    client = BridgeClient(session_settings(config, "backend"), subscribe_images=True)
    stopped = False
    try:
        client.wait_for_bridge(10.0)
        tw = config.twin
        nominal_hz = {
            "camera/frame": tw.camera_rate_hz,
            "oct/bscan": tw.oct_rate_hz,
            "state/joints": tw.state_rate_hz,
            "heartbeat/bridge": 1 / config.bridge.heartbeat_period_s,
            "status": 10.0,
        }

        def off_rate(stats: dict) -> list[tuple[str, object]]:
            return [
                (name, stats[name])
                for name, hz in nominal_hz.items()
                if not 0.7 * hz <= stats[name].rate_hz <= 1.3 * hz + 1
                or not stats[name].age_s < 3.0 / hz + 0.05
            ]

        # Each stream at its rate over the 1 s window once it flows (the camera's worker
        # process starts within seconds: a busy machine's, later).
        deadline = time.monotonic() + 30.0
        while off_rate(stats := client.stream_stats()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not off_rate(stats), off_rate(stats)
        for s in stats.values():
            assert s.rejected_malformed == 0 and s.rejected_version == 0
        frame = client.frames.latest() if client.frames else None
        assert frame is not None and frame.encoding == "jpeg" and frame.width_px == 640
        bscan = client.bscans.latest() if client.bscans else None
        assert bscan is not None and len(bscan.data) == bscan.a_lines * bscan.depth_samples
        status = client.status.latest()
        assert status is not None and status.time_mode == "realtime" and status.backend_alive
        assert status.joint_loop_hz >= 200
        bridge.stop()
        stopped = True
        time.sleep(0.5)
        assert client.stream_stats()["oct/bscan"].age_s >= 0.45
        assert not client.presence().alive
    finally:
        # Closed whatever failed: an open session's delivery threads outlive the run.
        if not stopped:
            bridge.stop()
        client.close()


def test_a_flood_of_garbage_in_real_time_is_counted_and_moves_nothing(twin_config) -> None:  # type: ignore[no-untyped-def]
    config = twin_config()
    bridge = BridgeSim(config)
    bridge.start()
    client = BridgeClient(session_settings(config, "backend"), subscribe_images=False)
    try:
        client.wait_for_bridge(10.0)
        x0 = _position(client)
        rng = np.random.default_rng(0)
        good = cdr.encode(msg.JointCommand(position=x0 + 1.0))
        n = 400
        for i in range(n):
            data = bytearray(good)
            for j in rng.integers(0, len(data), 4):
                data[j] = int(rng.integers(0, 256))
            payload = bytes(data[: int(rng.integers(0, len(data)))])  # always cut short
            key = keys.CMD_JOINTS if i % 2 == 0 else keys.HEARTBEAT_BACKEND
            client.session.put(keys.key(ROBOT, key), payload)
        status = _wait_status(client, lambda s: s.rejected_malformed >= n)
        assert status.commands_accepted == 0
        beats = client.bridge_heartbeat.received
        time.sleep(0.3)
        assert client.bridge_heartbeat.received > beats, "the bridge stopped beating"
        assert np.array_equal(_position(client), x0)
    finally:
        client.close()
        bridge.stop()


def test_out_of_order_measurements_on_the_bus_are_rejected_and_counted(lockstep) -> None:  # type: ignore[no-untyped-def]
    """A replayed, duplicated or back-dated joint state never becomes the latest measurement."""
    bridge, client = lockstep
    client.sim_step(0.02)
    real = client.joints.latest()
    assert real is not None
    # Put on the client's own session (its subscriber gets local puts): peers do not forward
    # between two other peers without a router.
    forger = client.session
    key = keys.key(ROBOT, keys.STATE_JOINTS)

    def forge(seq: int, stamp_ns: int) -> None:
        fake = msg.JointState(position=np.full(5, 7.0), velocity=np.zeros(5), target=np.zeros(5))
        fake.header = msg.Envelope(seq=seq, stamp_ns=stamp_ns)
        forger.put(key, cdr.encode(fake))

    h = real.header
    forge(h.seq + 100, h.stamp_ns - 1)  # a newer seq, an older time
    forge(h.seq, h.stamp_ns + 10**9)  # a duplicate seq
    forge(max(h.seq - 1, 1), h.stamp_ns + 10**9)  # an older seq
    deadline = time.monotonic() + 3
    while client.joints.stats().rejected_stale < 3:
        assert time.monotonic() < deadline, client.joints.stats()
        time.sleep(0.01)
    latest = client.joints.latest()
    assert latest is not None and not np.any(latest.position == 7.0)
    forge(h.seq + 100, h.stamp_ns + 1)  # in order: accepted (the check can tell)
    deadline = time.monotonic() + 3
    while (latest := client.joints.latest()) is None or latest.position[0] != 7.0:
        assert time.monotonic() < deadline, "an in-order message was not taken"
        time.sleep(0.01)
    assert client.joints.stats().rejected_stale == 3
