"""The routes' dependencies: who calls, the app's runtime and lease, the WebSocket check.

Who calls: ``Viewer``, ``Operator``, ``Admin``, ``Controlling`` (an operator holding the
control lease); the app's runtime: ``RuntimeDep``; its control lease: ``LeaseDep``. All are
async: they take microseconds (a stat of the tokens file, a hash, a lock), and a synchronous
dependency costs each request a hand-off to the thread pool and back, two waits for a CPU when a
browser shares the machine (the E-stop's time, bench_console_load).

Everything per app lives on ``app.state`` (set by :func:`~octscan.service.app.create_app`):
``runtime``, ``config``, ``tokens`` (the :class:`~octscan.service.access.TokenStore`, None with
auth disabled and none given), ``lease``, ``origins`` (the WebSocket Origin allow-list),
``viser_upstream`` (the 3D view's ``host:port``) and ``bscan_jpeg`` (the B-scan JPEG cache of
``/ws/bscans``). A token comes as
``Authorization: Bearer``, else the login cookie; a WebSocket may also pass it as ``?token=``
(:func:`admit`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.datastructures import State

from octscan.service.access import ControlLease, Principal, Role, user_config_dir
from octscan.service.web import WebRuntime

TOKEN_COOKIE = "octscan_token"
WS_POLICY_VIOLATION = 1008

ANYONE = Principal("local (auth disabled)", Role.ADMIN)
"""Who every caller is with ``service.auth`` disabled."""

bearer = HTTPBearer(auto_error=False, description="a token from `octscan token add`")
"""The security scheme of the OpenAPI document (the token may also come as a cookie)."""


def tokens_path(configured: str | None) -> Path:
    """``service.auth.tokens_file``, or ``<user config dir>/tokens.json``."""
    return Path(configured) if configured else user_config_dir() / "tokens.json"


def allowed_origins(config: Any) -> set[str]:
    """``service.auth.allowed_origins``, or the service's own URL (and localhost's)."""
    s = config.service
    if s.auth.allowed_origins:
        return {o.rstrip("/") for o in s.auth.allowed_origins}
    local = {"localhost", "127.0.0.1"} if s.host in ("127.0.0.1", "localhost") else set()
    return {f"http://{h}:{s.port}" for h in {s.host} | local}


LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
ANY_INTERFACE = ("0.0.0.0", "::", "")


def trusted_hosts(config: Any) -> list[str]:
    """``service.allowed_hosts``, or the names the service is reached by (see the config)."""
    s = config.service
    if s.allowed_hosts is not None:
        return list(s.allowed_hosts)
    if s.host in ANY_INTERFACE:
        return ["*"]
    return sorted({s.host, *LOOPBACK_NAMES}) if s.host in LOOPBACK_NAMES else [s.host]


def _bearer(headers: Any, cookies: Any, query: Any | None = None) -> str | None:
    value = headers.get("authorization", "")
    if value.lower().startswith("bearer "):
        return str(value[7:].strip())
    token = cookies.get(TOKEN_COOKIE)
    if token:
        return str(token)
    if query is not None and query.get("token"):
        return str(query.get("token"))
    return None


def principal_of(state: State, token: str | None) -> Principal | None:
    """Whose ``token`` is, for the app whose state this is (None: nobody's)."""
    if not state.config.service.auth.enabled:
        return ANYONE
    store = state.tokens
    return None if store is None else store.check(token)


Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def _principal(
    request: Request, credentials: HTTPAuthorizationCredentials | None, role: Role
) -> Principal:
    token = credentials.credentials if credentials is not None else None
    who = principal_of(request.app.state, token or _bearer(request.headers, request.cookies))
    if who is None:
        raise HTTPException(
            401, "missing or unknown token (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )  # fmt: skip
    if who.role < role:
        have, want = who.role.name.lower(), role.name.lower()
        raise HTTPException(403, f"{who.name!r} is a {have}: this needs {want}")
    return who


async def viewer(request: Request, credentials: Credentials) -> Principal:
    """A caller with a token of any role (401 without one)."""
    return _principal(request, credentials, Role.VIEWER)


async def operator(request: Request, credentials: Credentials) -> Principal:
    """An operator or an admin (403 for a viewer)."""
    return _principal(request, credentials, Role.OPERATOR)


async def admin(request: Request, credentials: Credentials) -> Principal:
    """An admin (403 for the others)."""
    return _principal(request, credentials, Role.ADMIN)


Viewer = Annotated[Principal, Depends(viewer)]
Operator = Annotated[Principal, Depends(operator)]
Admin = Annotated[Principal, Depends(admin)]


async def get_runtime(request: Request) -> WebRuntime:
    """The app's :class:`~octscan.service.web.WebRuntime` (async: no threadpool hop)."""
    value: WebRuntime = request.app.state.runtime
    return value


RuntimeDep = Annotated[WebRuntime, Depends(get_runtime)]


async def get_control_lease(request: Request) -> ControlLease:
    """The app's control lease (its runtime's; async: no threadpool hop)."""
    value: ControlLease = request.app.state.lease
    return value


LeaseDep = Annotated[ControlLease, Depends(get_control_lease)]


async def controlling(lease: LeaseDep, who: Operator) -> Principal:
    """An operator who holds the control lease (403 otherwise: LeaseRefused)."""
    lease.require(who)
    return who


Controlling = Annotated[Principal, Depends(controlling)]


async def admit(ws: WebSocket, subprotocol: str | None = None) -> Principal | None:
    """Accept a WebSocket, then check its Origin and token; close with 1008 if they fail.

    CORS does not cover WebSockets: a page of any origin may open one with the user's
    cookie, hence the Origin allow-list (a client that is not a browser sends none).
    ``subprotocol``: the one to accept with (a browser that offered one fails the handshake
    without it).
    """
    await ws.accept(subprotocol=subprotocol)
    state = ws.app.state
    origin = ws.headers.get("origin")
    if origin is not None and origin.rstrip("/") not in state.origins:
        await ws.close(WS_POLICY_VIOLATION, f"origin {origin} is not allowed")
        return None
    who = principal_of(state, _bearer(ws.headers, ws.cookies, ws.query_params))
    if who is None:
        await ws.close(WS_POLICY_VIOLATION, "missing or unknown token")
        return None
    return who
