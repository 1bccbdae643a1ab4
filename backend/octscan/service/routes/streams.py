"""The live streams (WebSockets): the dead-man enable, telemetry, frames and B-scans.

Each checks its Origin and token first (:func:`~octscan.service.deps.admit`). A slow client
skips messages; nothing here makes the control loop wait. ``/ws/frames`` and ``/ws/bscans``
send ``[4-byte little-endian n][n bytes of JSON header][JPEG]`` (:func:`_pack`); each B-scan is
encoded once for all of an app's viewers (``app.state.bscan_jpeg``). Both take an optional
``?max_hz=`` (a number > 0): at most that many messages a second, each the newest (the console
shows B-scans at 25 Hz: the 50 Hz it would drop cost its browser and the web process the
receiving and the encoding all the same); an invalid one closes the socket with code 1008 and a
reason naming it.

``/ws/telemetry``, ``/ws/frames`` and ``/ws/bscans`` also take ``?window=N`` (an integer, 1 to
``MAX_WINDOW``): flow control by the client. The service sends at most N messages the client
has not acknowledged; any text message from the client acknowledges one (:class:`AckWindow`).
Without it the service sends as fast as the socket takes them, and a browser whose page falls
behind queues them: on two cores a console's page ran 1-3 s late (its timers, its clicks, its
dead-man's "alive"), drawing under one frame a second. With it, a slow page gets fewer, newer
messages and stays on time.
"""

from __future__ import annotations

import asyncio
import functools
import json
import struct
from collections.abc import Callable
from typing import Any

import cv2
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from octscan.bridge.transport import NewestTaker
from octscan.controller.streams import POLL_S
from octscan.perception.estimator import decode_bscan
from octscan.service.deps import admit
from octscan.service.routes import _Route
from octscan.service.web import WebRuntime

router = APIRouter(route_class=_Route)

WS_TOO_BIG = 1009
WS_UNSUPPORTED = 1003
"""WebSocket close code: a message of a kind the endpoint does not take (RFC 6455)."""
WS_POLICY = 1008
MAX_HZ_LIMIT = 1000.0
MAX_WINDOW = 64


def _max_hz(ws: WebSocket) -> float | None:
    """``?max_hz=`` of the socket's URL (None: no limit); ValueError naming what is wrong."""
    raw = ws.query_params.get("max_hz")
    if raw is None:
        return None
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"max_hz must be a number, got {raw[:40]!r}") from None
    if not 0 < value <= MAX_HZ_LIMIT:  # NaN fails too
        raise ValueError(f"max_hz must be > 0 and <= {MAX_HZ_LIMIT:g}, got {raw[:40]!r}")
    return value


def _window(ws: WebSocket) -> int | None:
    """``?window=`` of the socket's URL (None: no flow control); ValueError naming what is wrong."""
    raw = ws.query_params.get("window")
    if raw is None:
        return None
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"window must be an integer, got {raw[:40]!r}") from None
    if not 1 <= value <= MAX_WINDOW:
        raise ValueError(f"window must be >= 1 and <= {MAX_WINDOW}, got {raw[:40]!r}")
    return value


class AckWindow:
    """Credit-based flow control of one socket: at most ``size`` messages unacknowledged.

    The client acknowledges a message with any text message (once it has handled it). ``size``
    None: no flow control, and nothing is read from the socket.
    """

    def __init__(self, ws: WebSocket, size: int | None, max_bytes: int) -> None:
        self.ws = ws
        self.size = size
        self.max_bytes = max_bytes
        self.outstanding = 0
        self.closed = False
        self._acked = asyncio.Event()
        self._reader: asyncio.Task[None] | None = None
        if size is not None:
            self._reader = asyncio.get_running_loop().create_task(self._read())

    async def turn(self) -> bool:
        """Wait until a message may be sent; False once the socket has closed."""
        while self.size is not None and self.outstanding >= self.size and not self.closed:
            self._acked.clear()
            await self._acked.wait()
        return not self.closed

    def sent(self) -> None:
        if self.size is not None:
            self.outstanding += 1

    def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()

    async def _read(self) -> None:
        try:
            while True:
                message = await self.ws.receive()
                if message["type"] == "websocket.disconnect":
                    return
                text = message.get("text") or message.get("bytes") or b""
                if len(text) > self.max_bytes:
                    await self.ws.close(WS_TOO_BIG, "message too big")
                    return
                self.outstanding = max(0, self.outstanding - 1)
                self._acked.set()
        except (WebSocketDisconnect, RuntimeError):
            return
        finally:
            self.closed = True
            self._acked.set()


def _flow(ws: WebSocket) -> tuple[float, AckWindow] | str:
    """The socket's ``max_hz`` interval and ack window, or the reason to refuse them."""
    try:
        max_hz = _max_hz(ws)
        window = _window(ws)
    except ValueError as exc:
        return str(exc)
    interval_s = 0.0 if max_hz is None else 1.0 / max_hz
    return interval_s, AckWindow(ws, window, ws.app.state.config.service.max_ws_message_bytes)


class BscanJpeg:
    """The newest B-scan's JPEG, encoded once for every viewer of one app."""

    def __init__(self) -> None:
        self.seq = -1
        self.jpeg = b""

    def of(self, scan: Any) -> bytes:
        if self.seq != scan.header.seq:
            ok, jpeg = cv2.imencode(".jpg", decode_bscan(scan), [cv2.IMWRITE_JPEG_QUALITY, 85])
            self.seq, self.jpeg = scan.header.seq, jpeg.tobytes() if ok else b""
        return self.jpeg


def _pack(header: dict[str, Any], payload: bytes) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<I", len(text)) + text + payload


def _jpeg_of_frame(frame: Any) -> bytes:
    from octscan.perception.estimator import decode_frame

    ok, buf = cv2.imencode(".jpg", decode_frame(frame), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes() if ok else b""


def _pack_frame(runtime: WebRuntime, frame: Any) -> bytes:
    header = {
        "seq": frame.header.seq,
        "stamp_ns": frame.header.stamp_ns,
        "width_px": frame.width_px,
        "height_px": frame.height_px,
        "overlay": runtime.overlay.get()[1],
    }
    return _pack(header, frame.data if frame.encoding == "jpeg" else _jpeg_of_frame(frame))


def _pack_bscan(encoded: BscanJpeg, scan: Any) -> bytes:
    jpeg = encoded.of(scan)
    header = {"seq": scan.header.seq, "stamp_ns": scan.header.stamp_ns,
              "a_lines": scan.a_lines, "depth_samples": scan.depth_samples,
              "start_radius_mm": scan.start_radius_mm,
              "depth_pixel_mm": scan.depth_pixel_mm}  # fmt: skip
    return _pack(header, bytes(jpeg))


async def _stream_newest(ws: WebSocket, cache: Any, pack: Callable[[Any], bytes]) -> None:
    """Send each newest message of a bridge stream once, as ``pack(message)`` bytes.

    At most ``?max_hz=`` a second when given: a message waits for its turn, and a newer one
    replaces it meanwhile; the same while the client's ``?window=`` is full.
    """
    if await admit(ws) is None:
        return
    flow = _flow(ws)
    if isinstance(flow, str):
        await ws.close(WS_POLICY, flow)
        return
    interval_s, window = flow
    taker = NewestTaker(cache)
    next_s = 0.0
    loop = asyncio.get_running_loop()
    try:
        while cache is not None:
            wait_s = next_s - loop.time()
            if wait_s > 0:
                await asyncio.sleep(wait_s)
            if not await window.turn():
                return
            message = taker.take()
            if message is None:
                await asyncio.sleep(POLL_S)
                continue
            await ws.send_bytes(pack(message))
            window.sent()
            next_s = loop.time() + interval_s
    except (WebSocketDisconnect, RuntimeError):
        return
    finally:
        window.close()


@router.websocket("/ws/enable")
async def ws_enable(ws: WebSocket) -> None:
    """The console's dead-man signal: any text message renews the holder's enable.

    A binary message is refused (closed with 1003, unsupported data): the enable is text.
    """
    who = await admit(ws)
    if who is None:
        return
    state = ws.app.state
    max_bytes = state.config.service.max_ws_message_bytes
    try:
        while True:
            message = await ws.receive()
            if message.get("type") == "websocket.disconnect":
                return
            text = message.get("text")
            if text is None:
                await ws.close(WS_UNSUPPORTED, "the enable signal is a text message")
                return
            if len(text) > max_bytes:
                await ws.close(WS_TOO_BIG, "message too big")
                return
            held = state.lease.enable(who)
            await ws.send_text("1" if held else "0")
    except (WebSocketDisconnect, RuntimeError):
        return


@router.websocket("/ws/telemetry")
async def ws_telemetry(ws: WebSocket) -> None:
    if await admit(ws) is None:
        return
    runtime: WebRuntime = ws.app.state.runtime
    flow = _flow(ws)
    if isinstance(flow, str):
        await ws.close(WS_POLICY, flow)
        return
    interval_s, window = flow
    version = 0
    loop = asyncio.get_running_loop()
    next_s = 0.0
    try:
        while True:
            wait_s = next_s - loop.time()
            if wait_s > 0:
                await asyncio.sleep(wait_s)
            if not await window.turn():
                return
            version, value = await runtime.telemetry.newer(version)
            await ws.send_text(json.dumps(value))
            window.sent()
            next_s = loop.time() + interval_s
    except (WebSocketDisconnect, RuntimeError):
        return
    finally:
        window.close()


@router.websocket("/ws/frames")
async def ws_frames(ws: WebSocket) -> None:
    runtime: WebRuntime = ws.app.state.runtime
    await _stream_newest(ws, runtime.client.frames, functools.partial(_pack_frame, runtime))


@router.websocket("/ws/bscans")
async def ws_bscans(ws: WebSocket) -> None:
    runtime: WebRuntime = ws.app.state.runtime
    pack = functools.partial(_pack_bscan, ws.app.state.bscan_jpeg)
    await _stream_newest(ws, runtime.client.bscans, pack)
