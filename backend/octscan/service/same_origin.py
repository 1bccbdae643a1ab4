"""Cross-site request forgery: a state-changing request must come from the console's own origin.

The login cookie is host-wide: browsers send it to every port of ``127.0.0.1``, and SameSite
counts all those ports as one site. A page served from another port of the same host (any
local program, a notebook, a dev server) could therefore ``fetch(..., {mode: "no-cors",
credentials: "include"})`` the service and have the browser attach the operator's cookie: a
"simple" request (a bodiless POST, a form body) needs no CORS preflight, and the service never
saw that it came from elsewhere.

:class:`SameOrigin` (ASGI, before the routes) refuses with 403 any request of an unsafe method
(POST, PUT, PATCH, DELETE) that

1. carries an ``Origin`` that is not one of the service's own (``service.auth.allowed_origins``,
   by default the URL it serves: :func:`~octscan.service.deps.allowed_origins`), or
2. says ``Sec-Fetch-Site: same-site`` or ``cross-site`` without such an allowed ``Origin``
   (another port of the same host is *same-site*; the console itself is *same-origin*), or
3. carries the login cookie and no ``Authorization`` header, and neither a JSON body
   (``Content-Type: application/json``) nor the ``X-Octscan-Request`` header. Both make the
   request non-simple: a page of another origin cannot send them without a CORS preflight,
   which the service does not answer. The console sends the header on every request.

A script with a bearer token (the CLI, :mod:`octscan.client`, curl) sends no ``Origin`` and no
cookie: nothing changes for it. The WebSockets have their own Origin check
(:func:`~octscan.service.deps.check_websocket`).
"""

from __future__ import annotations

import json
from typing import Any

from octscan.service.deps import TOKEN_COOKIE

UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
REQUEST_HEADER = "x-octscan-request"
"""The custom header the console sends with every request (any value)."""
SAFE_FETCH_SITES = frozenset({"same-origin", "none"})
"""``Sec-Fetch-Site`` values of the console's own requests ("none": typed in, a bookmark)."""


def _has_cookie(headers: dict[str, str], name: str) -> bool:
    return any(part.strip().startswith(name + "=") for part in headers.get("cookie", "").split(";"))


def refusal(headers: dict[str, str], allowed: set[str], cookie: str = TOKEN_COOKIE) -> str | None:
    """Why a request of an unsafe method with these headers (lower-case names) is refused, or None.

    ``allowed``: the origins the console is served from (``scheme://host:port``, no slash);
    ``cookie``: the login cookie's name. A request with no credentials at all passes (the
    routes answer it 401, naming the token it lacks).
    """
    origin = headers.get("origin")
    if origin is not None and origin.rstrip("/") not in allowed:
        return f"cross-site request refused: Origin {origin[:100]!r} is not this service's"
    site = headers.get("sec-fetch-site")
    if site is not None and site not in SAFE_FETCH_SITES and origin is None:
        return f"cross-site request refused: Sec-Fetch-Site {site[:20]!r} and no Origin"
    if "authorization" not in headers and _has_cookie(headers, cookie):
        content_type = headers.get("content-type", "").split(";")[0].strip().lower()
        if content_type != "application/json" and REQUEST_HEADER not in headers:
            return (
                "a browser's state-changing request must carry a JSON body or the "
                "X-Octscan-Request header (cross-site request protection)"
            )
    return None


class SameOrigin:
    """Refuse forged cross-site requests with 403 before the app sees them (ASGI middleware)."""

    def __init__(self, app: Any, allowed_origins: set[str]) -> None:
        self.app = app
        self.allowed = {o.rstrip("/") for o in allowed_origins}

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope.get("method", "GET").upper() not in UNSAFE_METHODS:
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers") or []}  # fmt: skip
        why = refusal(headers, self.allowed)
        if why is None:
            await self.app(scope, receive, send)
            return
        body = json.dumps({"detail": why}).encode()
        await send({"type": "http.response.start", "status": 403,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})  # fmt: skip
        await send({"type": "http.response.body", "body": body})
