"""A rogue zenoh session against the demo exactly as ``bash scripts/demo.sh`` starts it.

Before: the demo's twin listened on plain TCP with no access control, and a local process with
no credentials, using octscan's own CDR encoder, released the twin's E-stop, cleared its latch,
moved insertion by 1 mm and received every stream in 2 s. Now every link of the demo is TLS with
client certificates of a CA made for the run (octscan.bridge.pki): the same session, over TCP or
over TLS without such a certificate, gets 0 samples and changes nothing.

The rogue's own sessions are shown to work first (a control): against a plain zenoh peer of the
test's own they receive what they subscribe to, so their 0 against the demo is the demo's doing.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.processes import free_loopback_port

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "twin"


class Demo:
    def __init__(self, process: subprocess.Popen[str], url: str, token_file: Path) -> None:
        self.process, self.url, self.token_file = process, url, token_file
        self.lines: list[str] = []
        self.twin = self.controller = ""

    def _request(self, path: str, body: Any = None, method: str = "GET") -> Any:
        token = self.token_file.read_text().strip()
        data = None if body is None else json.dumps(body).encode()
        headers = {"authorization": f"Bearer {token}", "content-type": "application/json"}
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=headers)
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read())

    def status(self) -> Any:
        return self._request("api/status")

    def post(self, path: str, body: Any = None) -> Any:
        return self._request(path, body if body is not None else {}, "POST")


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Demo]:
    tmp = tmp_path_factory.mktemp("rogue")
    port, viser = free_loopback_port(), free_loopback_port()
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    cmd = ["bash", str(ROOT / "scripts" / "demo.sh"), "--port", str(port),
           "--set", f"service.viser_port={viser}",
           "--set", f"service.recordings_dir={json.dumps(str(tmp / 'scans'))}"]  # fmt: skip
    process = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                               env=env, start_new_session=True)  # fmt: skip
    d = Demo(process, f"http://127.0.0.1:{port}/", tmp / "config" / "octscan" / "token")
    reader = threading.Thread(target=lambda: d.lines.extend(iter(process.stderr.readline, "")),
                              daemon=True)  # type: ignore[union-attr]  # fmt: skip
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while True:
            assert process.poll() is None, "".join(d.lines)[-2000:]
            assert time.monotonic() < deadline, "".join(d.lines)[-2000:]
            text = "".join(d.lines)
            twin = re.search(r"the digital twin on (\S+)", text)
            controller = re.search(r"the controller on (\S+)", text)
            if twin and controller and d.token_file.is_file():
                try:
                    s = d.status()
                    if s["bridge"]["alive"] and (s["telemetry"] or {}).get("q") is not None:
                        d.twin, d.controller = twin.group(1), controller.group(1)
                        d.post("api/lease")
                        break
                except OSError:
                    pass
            time.sleep(0.2)
        yield d
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)


def _rogue_config(endpoint: str, tls: bool) -> zenoh.Config:
    """A client session to ``endpoint`` with no certificate of the run."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("connect/exit_on_failure", "false")
    if tls:
        # It trusts the system's roots (not the run's CA) and has no client certificate.
        conf.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    return conf


def _send_attack(
    session: zenoh.Session, seconds: float, who: str, *extra: tuple[str, bytes]
) -> None:
    """For ``seconds``, every 50 ms: an E-stop release, an acknowledgement, a joint command
    (insertion to 10 mm) and the ``extra`` (key suffix, payload) puts."""
    release = cdr.encode(msg.EStop(engage=False, reason=who))
    ack = cdr.encode(msg.FaultAck(code="", operator=who))
    deadline = time.monotonic() + seconds
    n = 0
    while time.monotonic() < deadline:
        session.put(keys.key(ROBOT, keys.CMD_ESTOP), release)
        session.put(keys.key(ROBOT, keys.CMD_ACK), ack)
        target = msg.JointCommand(position=np.array([0.0, 0.0, 10.0, 0.0, 0.0]),
                                  velocity_limit=np.full(5, 100.0))  # fmt: skip
        target.header = msg.Envelope(seq=10**6 + n)
        session.put(keys.key(ROBOT, keys.CMD_JOINTS), cdr.encode(target))
        for suffix, payload in extra:
            session.put(keys.key(ROBOT, suffix), payload)
        n += 1
        time.sleep(0.05)


def _attack(endpoint: str, tls: bool, seconds: float = 3.0) -> int:
    """What a rogue session receives in ``seconds`` while it sends an E-stop release, an
    acknowledgement and joint commands: the number of samples."""
    received: list[str] = []
    own = {keys.key(ROBOT, k) for k in (keys.CMD_ESTOP, keys.CMD_ACK, keys.CMD_JOINTS)}
    session = zenoh.open(_rogue_config(endpoint, tls))
    try:
        # Its own puts come back to its own subscriber (zenoh delivers locally): not counted.
        sub = session.declare_subscriber(
            "octscan/**",
            lambda s: None if str(s.key_expr) in own else received.append(str(s.key_expr)),
        )
        _send_attack(session, seconds, "rogue")
        sub.undeclare()
    finally:
        session.close()
    return len(received)


def test_the_rogues_sessions_work_where_nothing_stops_them():
    """The control: the same code against an open zenoh peer receives its own puts back."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    got: list[str] = []
    open_peer = zenoh.open(conf)
    try:
        sub = open_peer.declare_subscriber("octscan/**", lambda s: got.append(str(s.key_expr)))
        time.sleep(0.5)
        assert _attack(endpoint, tls=False, seconds=2.0) == 0  # nobody publishes to it
        assert got, "the rogue's puts never reached an open peer"
        sub.undeclare()
    finally:
        open_peer.close()


@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls-without-certificate"])
def test_a_rogue_session_gets_nothing_and_moves_nothing(demo: Demo, tls: bool):
    assert demo.twin.startswith("tls/") and demo.controller.startswith("tls/")
    demo.post("api/estop", {"reason": "the test engages it before the rogue tries"})
    deadline = time.monotonic() + 10
    while demo.status()["bridge"]["state"] != 2:  # the twin's own E-stop state
        assert time.monotonic() < deadline, demo.status()["bridge"]
        time.sleep(0.05)
    q_before = np.array(demo.status()["telemetry"]["q"])
    for endpoint in (demo.twin, demo.controller):
        target = endpoint if tls else endpoint.replace("tls/", "tcp/")
        assert _attack(target, tls) == 0, target
    status = demo.status()
    assert status["estop_engaged"] and status["bridge"]["state"] == 2, status["bridge"]
    np.testing.assert_allclose(np.array(status["telemetry"]["q"]), q_before, atol=1e-3)
    demo.post("api/estop/reset")


def _tls_dir(demo: Demo) -> Path:
    found = re.search(r"this run's certificates in (\S+?)\)", "".join(demo.lines))
    assert found, "the demo's log names no certificate directory"
    return Path(found.group(1))


def _bridge_state(demo: Demo, want: int, timeout_s: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while (status := demo.status())["bridge"]["state"] != want:
        assert time.monotonic() < deadline, status["bridge"]
        time.sleep(0.05)
    return status


def test_the_web_certificate_reads_but_neither_commands_nor_resets_nor_feeds_the_controller(
    demo: Demo,
):
    """Access control by role (octscan.bridge.acl): a process holding the web process's own
    certificate of the run (the side that faces browsers) connects, and receives the frames
    it may show, but its E-stop release, acknowledgement and joint commands never reach the
    twin, nor does a forged joint state reach the controller. It may stop the robot on
    ``cmd/stop``, which is the control: the same session's put does arrive where allowed."""
    from dataclasses import replace

    from octscan.bridge.pki import TlsFiles
    from octscan.bridge.transport import SessionSettings, zenoh_config

    demo.post("api/estop", {"reason": "engaged before the web certificate tries"})
    _bridge_state(demo, 2)
    before = demo.status()
    joints_before = demo._request("api/streams")["state/joints"]
    # The certificate without its session-side rules: what a subverted web process could send.
    files = replace(TlsFiles.of(_tls_dir(demo), "web"), role="")
    session = zenoh.open(
        zenoh_config(SessionSettings(connect=(demo.twin, demo.controller), tls=files))
    )
    got: dict[str, int] = {}
    own = {keys.key(ROBOT, k) for k in (keys.CMD_ESTOP, keys.CMD_ACK, keys.CMD_JOINTS,
                                        keys.CMD_STOP, keys.STATE_JOINTS)}  # fmt: skip

    def count(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key not in own:
            got[key] = got.get(key, 0) + 1

    try:
        # A subscriber on "octscan/**" gets nothing (no rule includes it); on a stream the
        # web may read, the stream.
        sub = session.declare_subscriber(keys.key(ROBOT, keys.CAMERA_FRAME), count)
        release = cdr.encode(msg.EStop(engage=False, reason="web certificate"))
        forged = msg.JointState(position=np.array([0.0, 0.0, 0.0, -4.7, 0.0]),
                                velocity=np.zeros(5), target=np.zeros(5))  # fmt: skip
        forged.header = msg.Envelope(seq=2**62, stamp_ns=time.time_ns() + 10**12)
        # A reset on cmd/stop is refused by the twin too; the forged state goes to the controller.
        _send_attack(session, 3.0, "web certificate", (keys.CMD_STOP, release),
                     (keys.STATE_JOINTS, cdr.encode(forged)))  # fmt: skip
        status = demo.status()
        assert status["estop_engaged"] and status["bridge"]["state"] == 2, status["bridge"]
        np.testing.assert_allclose(status["telemetry"]["q"], before["telemetry"]["q"], atol=1e-3)
        joints = demo._request("api/streams")["state/joints"]
        assert joints["last_seq"] < 2**40, joints  # the forged one was never seen
        for counter in ("rejected_malformed", "rejected_stale", "rejected_version"):
            assert joints[counter] == joints_before[counter], (counter, joints)
        assert got.get(keys.key(ROBOT, keys.CAMERA_FRAME), 0) > 0, got  # it may read frames

        # The control: the web process may stop the robot, on cmd/stop.
        demo.post("api/estop/reset")
        deadline = time.monotonic() + 10
        while demo.status()["bridge"]["state"] == 2:
            assert time.monotonic() < deadline, "the E-stop reset never reached the twin"
            time.sleep(0.05)
        session.put(keys.key(ROBOT, keys.CMD_STOP),
                    cdr.encode(msg.EStop(engage=True, reason="the web process stops")))  # fmt: skip
        _bridge_state(demo, 2)
        sub.undeclare()
    finally:
        session.close()
    demo.post("api/estop", {"reason": "the controller told too"})
    demo.post("api/estop/reset")
