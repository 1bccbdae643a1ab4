"""Who may do what: tokens and roles, the single control lease, WebSocket admission, limits.

The claims of the access design (octscan.service.access): an unauthenticated client can do
nothing (401; WebSockets closed with 1008), a viewer watches but cannot start, an operator moves
the robot only while holding the lease, taken over only explicitly; anyone authenticated may
pause and E-stop; no motion command leaves the service without the lease.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from octscan.bridge import keys
from octscan.bridge import messages as msg
from octscan.bridge.transport import SessionSettings, StreamCache, open_session
from octscan.service.access import Role
from octscan.service.app import create_app
from twin_service import local_client

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture(scope="module")
def service(
    tmp_path_factory: pytest.TempPathFactory, twin_service: Any, scan_end: Any
) -> Iterator[dict[str, Any]]:
    with twin_service(tmp_path_factory.mktemp("scans")) as (client, runtime, config):
        tokens = client.tokens
        app = create_app(client.web, tokens=tokens)

        def as_role(role: Role, name: str) -> TestClient:
            token = tokens.add(name, role)
            return local_client(app, headers={"authorization": f"Bearer {token}"})

        yield {
            "operator": client, "runtime": runtime, "config": config, "wait": scan_end,
            "anonymous": local_client(app), "viewer": as_role(Role.VIEWER, "a viewer"),
            "operator2": as_role(Role.OPERATOR, "second operator"),
            "admin": as_role(Role.ADMIN, "an admin"),
        }  # fmt: skip


@pytest.fixture(autouse=True)
def lease_back(service):
    """Each test starts with the first operator holding the lease and no scan running."""
    yield
    op = service["operator"]
    op.post("/api/lease", json={"takeover": True})
    status = op.get("/api/status").json()
    if status["scan"] and status["scan"]["state"] not in ("done", "aborted", "fault"):
        op.post("/api/scan/abort")
        service["wait"](op, status["scan"]["id"])
    if status["estop_engaged"]:
        op.post("/api/estop/reset")


def _ws_close_code(client: TestClient, path: str, **kwargs: Any) -> int | None:
    """The close code the service sends right after the handshake (None: it stayed open)."""
    with client.websocket_connect(path, **kwargs) as ws:
        try:
            message = ws.receive()
        except WebSocketDisconnect as exc:
            return int(exc.code)
        return int(message["code"]) if message.get("type") == "websocket.close" else None


def test_an_unauthenticated_client_can_do_nothing(service):
    anon = service["anonymous"]
    for method, path in [("get", "/api/status"), ("get", "/api/scans"), ("get", "/api/streams"),
                         ("post", "/api/path"), ("post", "/api/scan/start"),
                         ("post", "/api/scan/pause"), ("post", "/api/estop"),
                         ("post", "/api/lease"), ("get", "/api/config")]:  # fmt: skip
        r = getattr(anon, method)(path)
        assert r.status_code == 401, (path, r.status_code)
        assert "token" in r.json()["detail"]
    for path in ("/ws/telemetry", "/ws/frames", "/ws/bscans", "/ws/enable"):
        assert _ws_close_code(anon, path) == 1008, path
    bad = local_client(anon.app, headers={"authorization": "Bearer not-a-token"})
    assert bad.get("/api/status").status_code == 401
    assert _ws_close_code(anon, "/ws/telemetry?token=not-a-token") == 1008


def test_a_viewer_watches_but_cannot_move_the_robot(service):
    viewer = service["viewer"]
    assert viewer.get("/api/status").status_code == 200
    with viewer.websocket_connect("/ws/telemetry") as ws:
        assert "mode" in json.loads(ws.receive_text())
    for path in ("/api/path", "/api/scan/start", "/api/scan/resume", "/api/scan/abort",
                 "/api/lease", "/api/path/check"):  # fmt: skip
        r = viewer.post(path, json={"image_points": POLYLINE} if "path" in path else None)
        assert r.status_code == 403, (path, r.status_code, r.text)
        assert "viewer" in r.json()["detail"]
    # Anyone authenticated may pause (409 here: nothing runs) and E-stop.
    assert viewer.post("/api/scan/pause").status_code == 409
    assert viewer.post("/api/estop", json={"reason": "viewer test"}).status_code == 200
    assert service["operator"].post("/api/estop/reset").status_code == 200


def test_only_an_admin_reads_the_configuration(service):
    assert service["operator"].get("/api/config").status_code == 403
    r = service["admin"].get("/api/config")
    assert r.status_code == 200 and r.json()["service"]["auth"]["enabled"] is True


def test_two_operators_contend_for_the_lease_and_takeover_is_explicit(service, until):
    a, b = service["operator"], service["operator2"]
    assert a.get("/api/lease").json()["holder"] == "test operator"
    r = b.post("/api/lease")
    assert r.status_code == 409 and "takeover" in r.json()["detail"]
    r = b.post("/api/path", json={"image_points": POLYLINE})
    assert r.status_code == 403 and "test operator" in r.json()["detail"]
    assert a.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = a.post("/api/scan/start").json()["id"]
    until(lambda: a.get(f"/api/scans/{scan_id}").json()["state"] in ("positioning", "tracking"))
    # B takes over: A's scan pauses at once, A can no longer resume or abort it; B can.
    assert b.post("/api/lease", json={"takeover": True}).json()["holder"] == "second operator"
    until(lambda: a.get(f"/api/scans/{scan_id}").json()["state"] == "paused")
    assert a.post("/api/scan/resume").status_code == 403
    assert a.post("/api/scan/abort").status_code == 403
    events = [e["text"] for e in a.get("/api/events").json()]
    assert any("taken over by 'second operator'" in t for t in events)
    assert b.post("/api/scan/abort").status_code == 200
    assert service["wait"](a, scan_id)["state"] == "aborted"


def runtime_events(client: TestClient) -> list[str]:
    """The service's event log, as text (for a failure's message)."""
    return [f"{e['kind']}: {e['text']}" for e in client.get("/api/events").json()][-15:]


def test_no_motion_command_leaves_the_service_without_the_lease(service, until):
    """What the robot got, from its own joint state: after the lease goes, only the hold."""
    op, runtime, config = service["operator"], service["runtime"], service["config"]
    listener = open_session(SessionSettings(connect=(config.bridge.endpoint,)))
    states: list[tuple[float, msg.JointState]] = []

    def seen(state: msg.JointState) -> None:
        states.append((time.monotonic(), state))

    cache = StreamCache(listener, config.bridge.robot_id, keys.STATE_JOINTS, msg.JointState, seen)
    try:
        op.post("/api/path", json={"image_points": POLYLINE})
        scan_id = op.post("/api/scan/start").json()["id"]

        # Moving: 20 steps commanded, positioning or tracking (where the robot was left by the
        # tests before decides how long positioning takes: seconds, or more). Or over: then the
        # summary says why.
        deadline = time.monotonic() + 40
        while True:
            scan = op.get(f"/api/scans/{scan_id}").json()
            if scan["state"] in ("done", "aborted", "fault"):
                break
            if scan["state"] in ("positioning", "tracking") and scan["steps"] >= 20:
                break
            assert time.monotonic() < deadline, (scan, runtime_events(op))
            time.sleep(0.02)
        assert scan["state"] in ("tracking", "positioning"), (scan, runtime_events(op))
        assert op.delete("/api/lease").json()["holder"] is None
        released = time.monotonic()
        until(lambda: op.get(f"/api/scans/{scan_id}").json()["state"] == "paused")
        time.sleep(0.6)
        after = [s for t, s in states if t > released + 0.15]
        assert len(after) > 20
        targets = np.array([s.target for s in after])
        assert np.ptp(targets, axis=0).max() < 1e-9  # one target: no motion commanded
        # The hold keeps coming, always the same target: the robot follows it. This module's
        # controller runs inside the test runner at an ordinary priority, beside a real-time
        # twin: on a loaded machine a re-send can come late, and the twin's own watchdog then
        # holds for a moment (MOTION_HOLDING), the target unchanged. Never stopped (a latch).
        assert after[-1].last_command_seq > after[0].last_command_seq
        motions = [s.motion for s in after]
        following = motions.count(msg.JointState.MOTION_FOLLOWING)
        assert following >= 0.5 * len(motions), motions
        assert msg.JointState.MOTION_STOPPED not in motions, motions
        assert op.post("/api/scan/resume").status_code == 403  # resuming needs the lease
        assert runtime.lease.holder() is None
    finally:
        del cache
        listener.close()


def test_a_console_that_stops_its_enable_signal_pauses_the_scan(service, until):
    op, config = service["operator"], service["config"]
    assert op.post("/api/lease", json={"deadman": True}).status_code == 200
    op.post("/api/path", json={"image_points": POLYLINE})
    with op.websocket_connect("/ws/enable") as ws:
        scan_id = op.post("/api/scan/start").json()["id"]
        for _ in range(20):  # 2 s of enable at 10 Hz: the scan runs
            ws.send_text("1")
            assert ws.receive_text() == "1"
            stopped = time.monotonic()  # the last enable the service has seen
            time.sleep(0.1)
        assert op.get(f"/api/scans/{scan_id}").json()["state"] in ("positioning", "tracking")
        state = until(lambda: op.get(f"/api/scans/{scan_id}").json()["state"] == "paused"
                      and time.monotonic())  # fmt: skip
    paused_after_s = state - stopped
    assert config.service.auth.enable_timeout_s <= paused_after_s + 0.05 < 1.0
    events = [e["text"] for e in op.get("/api/events").json()]
    assert any("enable signal stopped" in t for t in events)


def test_websockets_from_a_foreign_origin_are_refused(service):
    op, config = service["operator"], service["config"]
    evil = {"origin": "http://evil.example"}
    assert _ws_close_code(op, "/ws/telemetry", headers=evil) == 1008
    own = {"origin": f"http://127.0.0.1:{config.service.port}"}
    with op.websocket_connect("/ws/telemetry", headers=own) as ws:
        assert "mode" in json.loads(ws.receive_text())


def test_the_console_logs_in_with_a_cookie(service):
    token = service["operator"].tokens.add("cookie user", Role.VIEWER)
    browser = local_client(service["anonymous"].app)
    assert browser.post("/api/login", json={"token": "wrong"}).status_code == 401
    r = browser.post("/api/login", json={"token": token})
    assert r.status_code == 200 and r.json() == {"name": "cookie user", "role": "viewer"}
    assert "httponly" in r.headers["set-cookie"].lower()
    assert browser.get("/api/whoami").json()["name"] == "cookie user"
    with browser.websocket_connect("/ws/telemetry") as ws:  # the cookie admits it
        assert "mode" in json.loads(ws.receive_text())
    browser.post("/api/logout", headers={"x-octscan-request": "1"})  # as the console does
    assert browser.get("/api/status").status_code == 401


def test_oversized_bodies_and_websocket_messages_are_refused(service):
    op, config = service["operator"], service["config"]
    n = config.service.max_body_bytes // 7 + 1
    huge = b'{"image_points": [' + b"[1, 1]," * n + b"[1, 1]]}"
    assert len(huge) > config.service.max_body_bytes
    r = op.post("/api/path", content=huge, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "bytes" in r.json()["detail"]
    assert op.get("/api/path").status_code in (200, 404)  # the service goes on
    with op.websocket_connect("/ws/enable") as ws:
        ws.send_text("x" * (config.service.max_ws_message_bytes + 1))
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == 1009
