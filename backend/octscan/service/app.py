"""The HTTP face of the service: REST under ``/api``, live streams under ``/ws`` (FastAPI).

Handlers only call :class:`~octscan.service.web.WebRuntime`'s quick methods; nothing
here moves the robot or waits on it. OpenAPI is at ``/docs``. Errors are 4xx with a JSON
``{"detail": "..."}`` that names the problem: 404 an unknown scan, 409 a request that does not
fit the state (start while running), 422 a malformed body or a path the service cannot scan,
503 no bridge.

Laid out as FastAPI's full-stack template: this module builds the app (:func:`create_app`: the
per-app objects on ``app.state``, the body limit, the error handlers, the routers, the
console); :mod:`~octscan.service.schemas` holds the wire types (pydantic),
:mod:`~octscan.service.deps` the dependencies (who is calling, the runtime, the lease, the
WebSocket check), :mod:`~octscan.service.routes` one router per concern (``auth``, ``control``,
``scans``, ``streams``).

Streams (a slow client skips frames; the loop never waits on it):

- ``/ws/telemetry``: one JSON object per control step (mode, contact state, eta, errors, q and
  Delta q, QP status, active constraints and solve time, loop rate): a
  :class:`~octscan.service.schemas.Telemetry`.
- ``/ws/frames``: binary messages ``[4-byte little-endian n][n bytes of JSON header][JPEG]``,
  the header holding the frame's seq and capture stamp and the overlay
  (:class:`~octscan.service.schemas.Overlay`): the desired path in this frame, the desired
  point k, the probe's estimated image position and which path points are covered.
- ``/ws/bscans``: the same layout, the JPEG being the polar B-scan, the header its layout.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from octscan.controller.scans import RequestRefused
from octscan.errors import ConfigError, OctscanError
from octscan.service import openapi
from octscan.service.access import LeaseRefused, TokenStore
from octscan.service.deps import TOKEN_COOKIE as TOKEN_COOKIE
from octscan.service.deps import _bearer as _bearer
from octscan.service.deps import allowed_origins, tokens_path, trusted_hosts
from octscan.service.headers import SecurityHeaders
from octscan.service.routes import _Request as _Request
from octscan.service.routes.control import _finite as _finite
from octscan.service.routes.streams import BscanJpeg
from octscan.service.routes.streams import _jpeg_of_frame as _jpeg_of_frame
from octscan.service.routes.streams import _pack as _pack
from octscan.service.same_origin import SameOrigin
from octscan.service.web import WebRuntime


def create_app(
    runtime: WebRuntime, viser_url: str | None = None, tokens: TokenStore | None = None
) -> FastAPI:
    """The app for one runtime (the caller owns and closes the runtime).

    ``tokens``: who may use it; default ``service.auth.tokens_file``. With ``service.auth``
    disabled every request is an admin's.
    """
    app = openapi.api_app()
    config = runtime.config
    auth_config = config.service.auth
    store = tokens
    if store is None and auth_config.enabled:
        store = TokenStore(tokens_path(auth_config.tokens_file))
    app.state.runtime = runtime
    app.state.config = config
    app.state.tokens = store
    app.state.lease = runtime.lease
    app.state.origins = allowed_origins(config)
    # The 3D view: viser on loopback (``viser_url``), reached through /viewer (viewer_proxy).
    app.state.viser_upstream = _host_port_of(viser_url)
    app.state.bscan_jpeg = BscanJpeg()
    app.add_middleware(BodyLimit, max_bytes=config.service.max_body_bytes)
    app.add_middleware(SameOrigin, allowed_origins=app.state.origins)
    # A Host header that is not the service's own (DNS rebinding) gets 400.
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=trusted_hosts(config))
    app.add_middleware(SecurityHeaders)  # outermost

    @app.exception_handler(LeaseRefused)
    async def _lease(_request: Request, exc: LeaseRefused) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes each bad input back, and a NaN in it is not JSON (500).
        # Never a long input back either: a key or a message from a request is cut short.
        errors = [{"type": e.get("type"), "loc": [_short(part, 80) for part in e.get("loc", ())],
                   "msg": _short(e.get("msg", ""), 300)}
                  for e in exc.errors()[:MAX_REPORTED_ERRORS]]  # fmt: skip
        return JSONResponse({"detail": errors}, status_code=422)

    @app.exception_handler(RequestRefused)
    async def _refused(_request: Request, exc: RequestRefused) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status_code)

    @app.exception_handler(ConfigError)
    async def _bad_config(_request: Request, exc: ConfigError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(OctscanError)
    async def _octscan(_request: Request, exc: OctscanError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    _mount_console(app, console_dir(config.service.console_dir))
    return app


MAX_REPORTED_ERRORS = 20
"""A 422 names at most this many errors (a 20,000-point path may have as many)."""


def _short(value: Any, n: int) -> Any:
    """``value`` itself, or a string cut to ``n`` characters (with an ellipsis)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return value
    text = str(value)
    return text if len(text) <= n else text[: n - 1] + "…"


def _host_port_of(url: str | None) -> str | None:
    """``host:port`` of a URL (where the 3D view's viser listens), None without one."""
    if not url:
        return None
    parts = urlsplit(url)
    return parts.netloc or None


def console_dir(configured: str | None) -> Path:
    """Where the built console is: ``service.console_dir``, or the checkout's frontend/dist."""
    if configured is not None:
        return Path(configured)
    return Path(__file__).resolve().parents[3] / "frontend" / "dist"


def _mount_console(app: FastAPI, directory: Path) -> None:
    """The console at ``/`` when it is built; otherwise ``/`` says how to build it."""
    if (directory / "index.html").is_file():
        app.mount("/", StaticFiles(directory=directory, html=True), name="console")
        return

    @app.get("/", include_in_schema=False)
    def not_built() -> HTMLResponse:
        return HTMLResponse(
            "<h1>octscan</h1><p>The console is not built here "
            f"(no {directory}/index.html): <code>bash scripts/demo.sh</code> builds it, or "
            "<code>npm ci &amp;&amp; npm run build</code> in <code>frontend/</code>. "
            'The API is at <a href="docs">/docs</a>.</p>',
            status_code=503,
        )


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with 413, before the app reads them (ASGI)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
            await _too_large(send, self.max_bytes)
            return
        seen = 0

        async def counted() -> Any:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise _BodyTooLarge
            return message

        try:
            await self.app(scope, counted, send)
        except _BodyTooLarge:
            await _too_large(send, self.max_bytes)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send: Any, max_bytes: int) -> None:
    body = json.dumps({"detail": f"request body over {max_bytes} bytes"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})  # fmt: skip
    await send({"type": "http.response.body", "body": body})


def unpack(message: bytes) -> tuple[dict[str, Any], bytes]:
    """Split a ``/ws/frames`` or ``/ws/bscans`` message into its header and image bytes.

    The inverse of :func:`~octscan.service.routes.streams._pack`.
    """
    (n,) = struct.unpack_from("<I", message)
    return json.loads(message[4 : 4 + n]), message[4 + n :]
