"""Response headers that keep the console's pages to themselves (ASGI middleware).

Every HTTP response gets ``X-Content-Type-Options: nosniff``, ``Referrer-Policy: no-referrer``
and a Content-Security-Policy with ``frame-ancestors 'none'``: no page of another origin (of
another port of the same host, say) may frame the logged-in console and click through it.

The policies, by what is served:

- the console (``/`` and its assets): scripts and styles from the service only (no inline
  script: Vite's build has none), images from the service, ``blob:`` (the B-scan and frame
  JPEGs) and ``data:``, connections to the service (its WebSockets included), its module
  worker (the dead-man's enable timer), and frames of the service (the 3D view, proxied at
  ``/viewer/``);
- a scan's report (``/api/scans/<id>/report/...``): no script at all, its inline stylesheet
  and images;
- ``/docs`` and ``/redoc`` (FastAPI's pages, their scripts served here at ``DOCS_ASSETS``,
  each page with an inline script that starts it): scripts, styles and images of the service
  only, that inline script, ``blob:`` workers (ReDoc's), ``frame-ancestors 'none'``;
- the 3D view (``/viewer/``, viser's own page, proxied: inline scripts, WebGL, blob workers):
  only ``frame-ancestors 'self'`` (the console frames it; no other page may);
- everything else (JSON, recordings): ``default-src 'none'``.
"""

from __future__ import annotations

from typing import Any

COMMON = (
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
)
DOCS_ASSETS = "/docs-assets"
"""Where the API pages' scripts and styles are served (fastapi-offline's files)."""
DOCS_PATHS = ("/docs", "/redoc", DOCS_ASSETS)
REPORT_CSP = (
    "default-src 'none'; img-src 'self' data:; style-src 'unsafe-inline'; "
    "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)
NONE_CSP = "default-src 'none'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; worker-src 'self' blob:; connect-src 'self'; object-src 'none'; "
    "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
VIEWER_PATH = "/viewer"
VIEWER_CSP = "frame-ancestors 'self'"


def console_csp() -> str:
    """The console's policy (it frames only the service's own pages: the 3D view's proxy)."""
    return (
        "default-src 'self'; script-src 'self'; style-src 'self'; "
        "img-src 'self' blob: data:; connect-src 'self'; worker-src 'self'; "
        "frame-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
        "frame-ancestors 'none'"
    )


def policy_for(path: str, console: str) -> str:
    """The Content-Security-Policy of the response to ``path``."""
    if path.startswith(DOCS_PATHS):
        return DOCS_CSP
    if path == VIEWER_PATH or path.startswith(VIEWER_PATH + "/"):
        return VIEWER_CSP
    if path.startswith("/api/scans/") and "/report/" in path:
        return REPORT_CSP
    if path.startswith(("/api/", "/ws/")):
        return NONE_CSP
    return console  # the console's page and its assets


class SecurityHeaders:
    """Add :data:`COMMON` and the path's Content-Security-Policy to every HTTP response."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.console = console_csp()

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = str(scope.get("path", ""))

        async def with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", [])
                           if k.lower() != b"content-security-policy"]  # fmt: skip
                csp = policy_for(path, self.console)
                headers += [*COMMON, (b"content-security-policy", csp.encode())]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)
