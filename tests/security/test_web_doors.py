"""The web process's doors, tried as a page on another port or a careless client would.

Each test is one of the attacks that worked on the service before these protections: a forged
cross-site request with the login cookie, a second token under the operator's name, a weight
name that smuggled a value into a config override, out-of-range options, a page framing the
console, a huge key echoed back in a 422, a binary frame on the dead-man's socket.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from octscan.errors import OctscanError
from octscan.service.access import ControlLease, Principal, Role, TokenStore
from octscan.service.app import create_app
from octscan.service.schemas import MAX_PATH_POINTS
from twin_service import local_client

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]
OTHER_PORT = "http://127.0.0.1:19050"
FORGED = {"origin": OTHER_PORT, "sec-fetch-site": "same-site"}
"""What Chromium sends with a no-cors, credentialed fetch from a page on another port."""


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory, twin_service: Any) -> Iterator[Any]:
    """The layout ``octscan demo`` runs: the controller a process of its own (the 20,000-point
    check's load falls on the web process and its check worker, never on the loop's)."""
    with twin_service(tmp_path_factory.mktemp("scans"), split=True) as (client, runtime, config):
        yield client, config


def _cookie_browser(client: TestClient, role: Role, name: str) -> TestClient:
    """A browser logged in with the cookie (the console's way), no Authorization header."""
    token = client.tokens.add(name, role)  # type: ignore[attr-defined]
    browser = local_client(create_app(client.web, tokens=client.tokens))  # type: ignore[attr-defined]
    r = browser.post("/api/login", json={"token": token})
    assert r.status_code == 200, r.text
    return browser


def test_a_page_on_another_port_cannot_act_with_the_cookie(service):
    client, _ = service
    browser = _cookie_browser(client, Role.OPERATOR, "csrf victim")
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    before = client.get("/api/status").json()
    lease_before = client.get("/api/lease").json()
    attempts = [
        ("/api/lease", {}),  # bodiless: the lease taken with the dead-man off
        ("/api/lease", {"content": b"takeover=true",
                        "headers": {"content-type": "application/x-www-form-urlencoded"}}),
        ("/api/estop/reset", {}),
        ("/api/fault/ack", {}),
        ("/api/scan/start", {"content": b'{"x": 1}', "headers": {"content-type": "text/plain"}}),
        ("/api/estop", {}),
    ]  # fmt: skip
    for path, kwargs in attempts:
        headers = {**FORGED, **kwargs.pop("headers", {})}
        r = browser.post(path, headers=headers, **kwargs)
        assert r.status_code == 403 and "cross-site" in r.json()["detail"], (path, r.text)
        # The cookie alone, with no Origin (an older browser): refused as well.
        r = browser.post(path, **({"content": kwargs["content"]} if "content" in kwargs else {}))
        assert r.status_code == 403, (path, r.text)
    after = client.get("/api/status").json()
    assert client.get("/api/lease").json()["holder_id"] == lease_before["holder_id"]
    assert after["estop_engaged"] == before["estop_engaged"]
    assert (after["scan"] or {}).get("id") == (before["scan"] or {}).get("id")
    # The console itself (same origin, its header) still works with the same cookie.
    own = {"origin": f"http://127.0.0.1:{service[1].service.port}", "x-octscan-request": "1"}
    assert browser.get("/api/whoami").status_code == 200
    assert browser.post("/api/logout", headers=own).status_code == 200


def test_names_are_unique_and_the_lease_is_the_tokens(service, tmp_path: Path):
    store = TokenStore(tmp_path / "tokens.json")
    store.add("local operator", Role.OPERATOR)
    with pytest.raises(OctscanError, match="exists already"):
        store.add("local operator", Role.VIEWER)
    assert len(store) == 1
    # Two principals of one name (a store edited by hand): the lease tells them apart.
    lease = ControlLease(enable_timeout_s=0.5)
    operator = Principal("local operator", Role.OPERATOR, "aaaa")
    impostor = Principal("local operator", Role.VIEWER, "bbbb")
    lease.acquire(operator, deadman=True)
    assert lease.enable(impostor) is False  # the viewer's /ws/enable keeps nothing alive
    assert lease.enable(operator) is True
    assert lease.holds(operator) and not lease.holds(impostor)


def test_the_cli_refuses_a_second_token_of_a_name(tmp_path: Path, capsys):
    from octscan.cli import main

    tokens = tmp_path / "tokens.json"
    args = ["token", "add", "alice", "--role", "operator", "--set",
            f'service.auth.tokens_file="{tokens}"']  # fmt: skip
    assert main(args) == 0
    capsys.readouterr()
    assert main(args[:3] + ["--role", "viewer"] + args[5:]) != 0
    err = capsys.readouterr().err
    assert "exists already" in err and "Traceback" not in err


def test_option_names_and_values_are_an_allow_list(service):
    client, _ = service
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    before = client.get("/api/path").json()
    for options, word in [
        ({"weights": {"image=.inf #": 1}}, "image=.inf #"),
        ({"weights": {"image": 1e300}}, "weights"),
        ({"near_mm": 1e6}, "near_mm"),
        ({"contact_mm": -1e6}, "contact_mm"),
        ({"image_threshold_px": 1e9}, "image_threshold_px"),
    ]:
        r = client.post("/api/path", json={"image_points": POLYLINE, "options": options})
        assert r.status_code == 422 and word in r.text, (options, r.text)
    assert client.get("/api/path").json() == before  # nothing of it reached the scan's config


def test_a_422_never_echoes_a_long_input(service):
    client, _ = service
    key = "k" * 100_000
    r = client.post("/api/path", json={"image_points": POLYLINE, "options": {key: 1}})
    assert r.status_code == 422 and len(r.content) < 2_000, len(r.content)


def test_pages_may_not_be_framed_nor_sniffed(service):
    client, _ = service
    for path in ("/", "/api/status", "/docs", "/api/scans"):
        r = client.get(path)
        csp = r.headers.get("content-security-policy", "")
        assert "frame-ancestors 'none'" in csp, (path, csp)
        assert r.headers.get("x-content-type-options") == "nosniff", path
    console = client.get("/").headers["content-security-policy"]
    assert "script-src 'self'" in console and "unsafe-inline" not in console.split("style")[0]


def test_a_binary_frame_on_the_enable_socket_closes_it_cleanly(service):
    client, _ = service
    with client.websocket_connect("/ws/enable") as ws:
        ws.send_text("1")
        assert ws.receive_text() in ("0", "1")
        ws.send_bytes(b"\x00\x01")
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == 1003


def test_switching_the_dead_man_off_is_never_silent(service):
    client, _ = service
    assert client.post("/api/lease", json={"deadman": True}).status_code == 200
    r = client.post("/api/lease", json={})
    assert r.status_code == 200 and r.json()["deadman"] is False
    texts = [e["text"] for e in client.get("/api/events").json()]
    assert any("dead-man was switched off" in t for t in texts), texts[-5:]


def _zigzag(n: int) -> list[list[float]]:
    """``n`` drawn points over the image, row after row (200 to a row, 2 px apart)."""
    points = []
    for i in range(n):
        row, col = divmod(i, 200)
        u = 100.0 + 2.0 * (col if row % 2 == 0 else 199 - col)
        points.append([u, 100.0 + 2.5 * row])
    return points


def _dense(polyline: list[list[float]], n: int) -> list[list[float]]:
    """``n`` points along ``polyline``, evenly in its parameter."""
    p = np.asarray(polyline, dtype=float)
    t = np.linspace(0.0, len(p) - 1.0, n)
    i = np.minimum(t.astype(int), len(p) - 2)
    return (p[i] + (t - i)[:, None] * (p[i + 1] - p[i])).tolist()


def test_a_20000_point_path_check_during_a_scan_answers_and_the_scan_ends_done(service, scan_end):
    """The path check as a denial of service: 20,000 points (320 KB) once took 61 s on the
    loop's own process, the loop fell to 36 steps/s and the running scan faulted."""
    client, _ = service
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    # As the console does before Start: a first check, which also ends the check worker's
    # start (its imports took 3-5 s of a slow run's 7 s answer when the big check came first).
    assert client.post("/api/path/check", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 20
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < 10:
        assert time.monotonic() < deadline, "the scan never stepped"
        time.sleep(0.02)
    # 20,000 points drawn densely along a short path: checked, within the budget (1.5 s,
    # service.path_check_budget_s), the points it had no time for "not checked". Loosely
    # here: the 2 s figure is bench/bench_path_check_load.py's.
    t0 = time.monotonic()
    r = client.post("/api/path/check", json={"image_points": _dense(POLYLINE, MAX_PATH_POINTS)})
    took_s = time.monotonic() - t0
    assert r.status_code == 200, r.text[:300]
    assert took_s < 6.0, took_s
    # 20,000 points over the whole image: ~16,000 points (16 m of tissue) after resampling,
    # refused at once.
    t0 = time.monotonic()
    r = client.post("/api/path/check", json={"image_points": _zigzag(MAX_PATH_POINTS)})
    took_s = time.monotonic() - t0
    assert r.status_code == 422 and "after resampling" in r.text, r.text[:300]
    assert took_s < 6.0, took_s
    one_more = client.post("/api/path/check", json={"image_points": _zigzag(MAX_PATH_POINTS + 1)})
    assert one_more.status_code == 422 and str(MAX_PATH_POINTS) in one_more.text
    final = scan_end(client, scan_id, files=False)
    assert final["state"] == "done", final


def test_a_host_that_is_not_the_services_gets_400(service):
    """DNS rebinding: a page of evil.example whose name now points at 127.0.0.1."""
    client, _ = service
    assert client.get("/api/status").status_code == 200
    r = client.get("/api/status", headers={"host": "evil.example:8000"})
    assert r.status_code == 400
    assert client.get("/", headers={"host": "localhost:8000"}).status_code == 200


def test_the_api_pages_load_nothing_from_elsewhere(service):
    """/docs and /redoc once loaded their scripts from a public CDN."""
    import re

    client, _ = service
    for path in ("/docs", "/redoc"):
        page = client.get(path)
        assert page.status_code == 200, path
        sources = re.findall(r'(?:src|href)="([^"]+)"', page.text)
        assert sources and all(s.startswith("/") for s in sources), (path, sources)
        for source in sources:
            assert client.get(source).status_code == 200, source
        assert "https://" not in page.headers["content-security-policy"]
