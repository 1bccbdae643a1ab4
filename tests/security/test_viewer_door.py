"""The 3D view behind the web process's door (service/viewer_proxy.py).

viser itself had none: a page of another site opened its WebSocket and received the B-scan, the
paths, the instrument's pose and the tissue mesh, and any client could ask it for a public share
URL. Here viser listens on loopback and the browser reaches it through ``/viewer/``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
import viser
from starlette.websockets import WebSocketDisconnect

from octscan.processes import free_loopback_port
from octscan.service.access import Role
from octscan.service.app import create_app
from octscan.viz.scene3d import Scene3D
from twin_service import local_client

PROTOCOL = f"viser-v{viser.__version__}"
OTHER_PORT = "http://127.0.0.1:19050"
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
          "position": [0.0, 0.0, -100.0], "fov": 1.0, "near": 0.01, "far": 1000.0,
          "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, -1.0, 0.0]}  # fmt: skip
"""A browser's first camera message: viser counts a client once it came."""


@pytest.fixture(scope="module")
def door(tmp_path_factory: pytest.TempPathFactory, twin_service: Any) -> Iterator[dict[str, Any]]:
    """The service on the twin with a 3D view, and a viewer's and a stranger's clients."""
    with twin_service(tmp_path_factory.mktemp("scans")) as (client, runtime, config):
        web = client.web  # type: ignore[attr-defined]
        scene = Scene3D(web.base.model, web.base.plane, host="127.0.0.1", port=free_loopback_port())
        try:
            app = create_app(web, viser_url=scene.url, tokens=client.tokens)  # type: ignore[attr-defined]
            token = client.tokens.add("a viewer of the 3D view", Role.VIEWER)  # type: ignore[attr-defined]
            viewer = local_client(app, headers={"authorization": f"Bearer {token}"})
            stranger = local_client(app)
            yield {"viewer": viewer, "stranger": stranger, "scene": scene, "token": token}
        finally:
            scene.close()


def test_the_page_and_its_socket_need_a_token(door):
    assert door["stranger"].get("/viewer/").status_code == 401
    with door["stranger"].websocket_connect("/viewer", subprotocols=[PROTOCOL]) as ws:
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_bytes()
    assert closed.value.code == 1008
    page = door["viewer"].get("/viewer/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    # The console frames it; no other page may.
    assert page.headers["content-security-policy"] == "frame-ancestors 'self'"


def test_a_page_of_another_origin_cannot_open_the_socket(door):
    headers = {"origin": OTHER_PORT}
    with door["viewer"].websocket_connect("/viewer", subprotocols=[PROTOCOL],
                                          headers=headers) as ws:  # fmt: skip
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_bytes()
    assert closed.value.code == 1008 and "origin" in closed.value.reason


def test_a_viewer_gets_the_scene_through_the_proxy(door):
    with door["viewer"].websocket_connect("/viewer", subprotocols=[PROTOCOL]) as ws:
        assert ws.accepted_subprotocol == PROTOCOL
        first = ws.receive_bytes()  # viser's own message (msgpack, then its arrays' bytes)
        assert len(first) > 0
        # viser counts a client once its first camera message came: through the proxy too.
        ws.send_bytes(msgspec.msgpack.encode(CAMERA))
        deadline = time.monotonic() + 10
        while door["scene"].viewers() < 1:  # the proxy's connection, as viser counts it
            assert time.monotonic() < deadline, "viser never counted the proxied viewer"
            time.sleep(0.05)


def test_no_share_url_whoever_asks(door):
    sockets = door["scene"].server._websock_server
    assert viser._messages.ShareUrlRequest not in sockets._incoming_handlers
    from octscan.service.viewer_proxy import dropped

    request = msgspec.msgpack.encode({"type": "ShareUrlRequest"})
    assert dropped(request)
    assert not dropped(msgspec.msgpack.encode({"type": "ViewerCameraMessage"}))
    assert not dropped(b"\x00not msgpack at all")


def test_the_api_points_the_console_at_the_proxy(door):
    url = door["viewer"].get("/api/viewer").json()["url"]
    assert url is not None and url.endswith("/viewer/")
    assert str(door["scene"].url) not in url


def test_a_browser_socket_already_gone_ends_the_relay_quietly():
    # uvicorn raises on closing a socket whose browser has gone: that once reached the log as
    # "Exception in ASGI application" from the relay's last step.
    import asyncio

    from octscan.service.viewer_proxy import _relay

    class GoneBrowser:
        async def receive(self) -> dict[str, Any]:
            return {"type": "websocket.disconnect", "code": 1006}

        async def close(self) -> None:
            raise WebSocketDisconnect(1006)

    class QuietScene:
        def __aiter__(self) -> QuietScene:
            return self

        async def __anext__(self) -> bytes:
            await asyncio.sleep(3600)
            raise StopAsyncIteration

    asyncio.run(asyncio.wait_for(_relay(GoneBrowser(), QuietScene()), 5))
