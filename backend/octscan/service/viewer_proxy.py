"""The 3D view (viser) behind the web process's door: its page, files and WebSocket, proxied.

viser has no access control of its own: anyone who reaches its port gets the scene (the tissue,
the paths, the instrument's pose, the live B-scan), and any client may ask it for a public share
URL (a tunnel to viser's share service). So viser listens on 127.0.0.1 only
(``service.viser_port``), and browsers reach it through the web process:

- ``GET /viewer/`` and ``GET /viewer/{path}``: viser's page and files, for a viewer's token (the
  login cookie, as the console's iframe sends it);
- ``WS /viewer``: the page's WebSocket (viser's client connects to its page's URL), after the
  same Origin and token checks as every stream (:func:`~octscan.service.deps.admit`), relayed
  both ways with viser's subprotocol. A client's share-URL messages are dropped here, and the
  scene's server has no handler for them either (:class:`~octscan.viz.scene3d.Scene3D`).

So ``--host 0.0.0.0`` exposes nothing of the 3D view without a token.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import httpx
import msgspec
import websockets
from fastapi import APIRouter, HTTPException, Request, Response, WebSocket
from fastapi.responses import RedirectResponse
from starlette.websockets import WebSocketDisconnect

from octscan.service.deps import Viewer, admit

router = APIRouter()

PASSED_HEADERS = ("content-type", "cache-control", "etag", "last-modified")
"""Headers of viser's answers that reach the browser (no encoding: httpx has decoded it)."""
DROPPED_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
"""viser client messages the proxy never forwards."""
UPSTREAM_TIMEOUT_S = 10.0


def upstream_of(state: Any) -> str:
    """``host:port`` of the scene's viser server, or a 404 naming why there is none."""
    upstream: str | None = getattr(state, "viser_upstream", None)
    if not upstream:
        raise HTTPException(404, "no 3D view (service.viser_port is 0)")
    return upstream


def dropped(message: bytes) -> bool:
    """Whether a client's binary message is one the proxy drops (a share-URL request)."""
    try:
        decoded = msgspec.msgpack.decode(message)  # as viser's server reads them
    except msgspec.DecodeError:  # not msgpack: viser's server cannot read it either
        return False
    return isinstance(decoded, dict) and decoded.get("type") in DROPPED_MESSAGES


@router.get("/viewer", include_in_schema=False)
async def viewer_root(_: Viewer) -> RedirectResponse:
    return RedirectResponse("/viewer/")


@router.get("/viewer/{path:path}", include_in_schema=False)
async def viewer_file(request: Request, path: str, _: Viewer) -> Response:
    """The 3D view's page (``/viewer/``) or one of its files, from viser."""
    upstream = upstream_of(request.app.state)
    try:
        async with httpx.AsyncClient(timeout=UPSTREAM_TIMEOUT_S) as client:
            answer = await client.get(f"http://{upstream}/{path}", params=request.query_params)
    except httpx.HTTPError as exc:
        raise HTTPException(502, f"the 3D view does not answer ({type(exc).__name__})") from None
    headers = {k: answer.headers[k] for k in PASSED_HEADERS if k in answer.headers}
    return Response(answer.content, answer.status_code, headers=headers)


@router.websocket("/viewer")
async def viewer_socket(ws: WebSocket) -> None:
    """The 3D view's WebSocket to viser, relayed once the Origin and the token pass."""
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",")]
    protocols = [websockets.Subprotocol(p) for p in offered if p.startswith("viser-v")]
    if await admit(ws, subprotocol=protocols[0] if protocols else None) is None:
        return
    try:
        upstream = upstream_of(ws.app.state)
    except HTTPException as exc:
        await ws.close(1011, str(exc.detail))
        return
    try:
        async with websockets.connect(
            f"ws://{upstream}", subprotocols=protocols or None, max_size=None, compression=None,
            open_timeout=UPSTREAM_TIMEOUT_S,
        ) as scene:  # fmt: skip
            await _relay(ws, scene)
    except (OSError, websockets.exceptions.WebSocketException):
        with contextlib.suppress(RuntimeError):
            await ws.close(1011, "the 3D view does not answer")


async def _relay(browser: WebSocket, scene: Any) -> None:
    """Both directions until either side closes."""

    async def to_scene() -> None:
        while True:
            message = await browser.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                if not dropped(message["bytes"]):
                    await scene.send(message["bytes"])
            elif message.get("text") is not None:
                await scene.send(message["text"])

    async def to_browser() -> None:
        async for message in scene:
            if isinstance(message, bytes):
                await browser.send_bytes(message)
            else:
                await browser.send_text(message)

    tasks = [asyncio.create_task(to_scene()), asyncio.create_task(to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(
                asyncio.CancelledError, WebSocketDisconnect, RuntimeError,
                websockets.exceptions.ConnectionClosed,
            ):  # fmt: skip
                await task
        # (The browser may have gone first: closing then raises, with nothing left to do.)
        with contextlib.suppress(RuntimeError, OSError, WebSocketDisconnect):
            await browser.close()
