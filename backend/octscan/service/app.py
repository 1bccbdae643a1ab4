"""The HTTP face of the service: REST under ``/api``, live streams under ``/ws`` (FastAPI).

Handlers only call :class:`~octscan.service.runtime.ServiceRuntime`'s quick methods; nothing
here moves the robot or waits on it. OpenAPI is at ``/docs``. Errors are 4xx with a JSON
``{"detail": "..."}`` that names the problem: 404 an unknown scan, 409 a request that does not
fit the state (start while running), 422 a malformed body or a path the service cannot scan,
503 no bridge.

Streams (a slow client skips frames; the loop never waits on it):

- ``/ws/telemetry``: one JSON object per control step (mode, contact state, eta, errors, q and
  Delta q, QP status, active constraints and solve time, loop rate).
- ``/ws/frames``: binary messages ``[4-byte little-endian n][n bytes of JSON header][JPEG]``,
  the header holding the frame's seq and capture stamp and the overlay: the desired path in this
  frame, the desired point k, the probe's estimated image position and which path points are
  covered.
- ``/ws/bscans``: the same layout, the JPEG being the polar B-scan, the header its layout.
"""

from __future__ import annotations

import asyncio
import gc
import json
import struct
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
from fastapi import (
    Depends,
    FastAPI,
    HTTPException,
    Query,
    Request,
    Response,
    WebSocket,
    WebSocketDisconnect,
)
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, field_validator

from octscan.bridge.transport import NewestTaker
from octscan.errors import ConfigError, OctscanError
from octscan.perception.estimator import decode_bscan
from octscan.service.access import (
    ControlLease,
    LeaseRefused,
    Principal,
    Role,
    TokenStore,
    user_config_dir,
)
from octscan.service.runtime import RequestRefused, Scan, ServiceRuntime
from octscan.service.scan_path import PRESETS, ScanPath
from octscan.service.streams import POLL_S

API_VERSION = "1"


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ScanOptions(_Body):
    """Controller options for the scan of this path (the config's values where absent)."""

    use_thresholds: bool | None = Field(None, description="control.use_thresholds (Algorithm 1)")
    orientation_threshold: float | None = Field(None, gt=0, description="e_o,t")
    image_threshold_px: float | None = Field(None, gt=0, description="e_i,t [px]")
    max_steps: int | None = Field(None, ge=1, le=100000, description="control.max_steps")
    near_mm: float | None = Field(None, gt=0, description="eta_2 [mm per step]")
    contact_mm: float | None = Field(None, lt=0, description="eta_3 [mm per step]")
    weights: dict[str, float] | None = Field(
        None, description="control.weights: orientation, image, depth, camera, regularization"
    )

    def overrides(self) -> list[str]:
        """The options as config overrides (``--set`` syntax)."""
        keys = {
            "use_thresholds": "control.use_thresholds",
            "orientation_threshold": "control.orientation_threshold",
            "image_threshold_px": "control.image_threshold_px",
            "max_steps": "control.max_steps",
            "near_mm": "control.eta.near_mm",
            "contact_mm": "control.eta.contact_mm",
        }
        out = [f"{key}={json.dumps(getattr(self, name))}" for name, key in keys.items()
               if getattr(self, name) is not None]  # fmt: skip
        for name, value in (self.weights or {}).items():
            out.append(f"control.weights.{name}={json.dumps(value)}")
        return out


MAX_PATH_POINTS = 20000
"""Drawn points a path may have (a freehand stroke keeps a point every 4 px)."""

FinitePx = Annotated[float, Field(allow_inf_nan=False)]
"""A pixel coordinate: a finite number."""
PixelPoint = Annotated[list[FinitePx], Field(min_length=2, max_length=2)]
"""[u, v] [px]."""


class PathRequest(_Body):
    """A scan path: pixels of the current endoscope frame, or a named preset."""

    image_points: list[PixelPoint] | None = Field(
        None, description="[[u, v], ...] in pixels of the current endoscope frame",
        max_length=MAX_PATH_POINTS,
    )  # fmt: skip
    preset: str | None = Field(None, description=f"one of {', '.join(PRESETS)}")
    visibility_rect_px: list[FinitePx] | None = Field(
        None, description="[u_min, v_min, u_max, v_max]; default: control.visibility_rect_px",
        min_length=4, max_length=4,
    )  # fmt: skip
    options: ScanOptions | None = None

    @field_validator("image_points", mode="before")
    @classmethod
    def _not_too_many(cls, value: Any) -> Any:
        # Refuse a huge path by its length first, not after validating every point of it.
        if isinstance(value, list) and len(value) > MAX_PATH_POINTS:
            raise ValueError(f"at most {MAX_PATH_POINTS} points, got {len(value)}")
        return value


class PathResponse(BaseModel):
    points: int
    """Desired points after resampling along the tissue."""
    length_mm: float
    drawn_px: list[list[float]]
    visibility_rect_px: list[float]


class ScanSummary(BaseModel):
    id: str
    state: str
    reason: str
    started_at_s: float
    ended_at_s: float | None
    path_points: int
    steps: int
    k: int
    report: str = "none"
    """The report: ``pending`` (an ended scan's report being written), ``written``, ``failed``,
    ``none`` (a running scan, or one that took no step)."""


class BridgeInfo(BaseModel):
    robot: str
    alive: bool
    since_s: float
    heartbeat_age_s: float | None
    state: int | None
    active_faults: list[str]
    time_mode: str | None
    heartbeat_silence_s: float | None = None
    """Since the newest heartbeat was sent, by the service's heartbeat watchdog."""
    losses: int = 0
    """Times the watchdog declared the bridge lost since the service started."""
    max_silence_s: float = 0.0
    """The longest heartbeat silence seen while the bridge counted as alive."""
    watchdog_priority: str = "normal"
    """The watchdog thread's scheduling (SCHED_FIFO where allowed: octscan.realtime)."""


class ServiceStatus(BaseModel):
    api_version: str
    perception_mode: str
    bridge: BridgeInfo
    scan: ScanSummary | None
    path_set: bool
    loop_hz: float
    telemetry: dict[str, Any] | None
    events: list[dict[str, Any]]
    estop_engaged: bool
    fault_latched: dict[str, Any] | None = None
    """What an operator must acknowledge (POST /api/fault/ack) before the next scan:
    ``service`` (the service's own latch, e.g. the bridge lost mid-scan) and ``bridge`` (the
    bridge's latched faults, e.g. command_timeout); None when nothing is latched."""
    camera_rate_hz: float
    oct_rate_hz: float
    frame_size_px: list[int]
    """[width, height] of the endoscope frames."""
    default_visibility_rect_px: list[float]
    """control.visibility_rect_px: the rectangle a path gets when it names none."""


class EStopRequest(_Body):
    reason: str = Field("E-stop pressed by the operator", max_length=200)


class LeaseRequest(_Body):
    takeover: bool = Field(False, description="take the lease from whoever holds it")
    deadman: bool = Field(
        False, description="a console: pause the scan when its enable signal (/ws/enable) stops"
    )


class LoginRequest(_Body):
    token: str = Field(..., min_length=1, max_length=200)


TOKEN_COOKIE = "octscan_token"
WS_POLICY_VIOLATION = 1008
WS_TOO_BIG = 1009


FILES_WAIT_S = 30.0
"""How long a download of an ended scan's file waits for the recording to be closed."""


def tokens_path(configured: str | None) -> Path:
    """``service.auth.tokens_file``, or ``<user config dir>/tokens.json``."""
    return Path(configured) if configured else user_config_dir() / "tokens.json"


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


def allowed_origins(config: Any) -> set[str]:
    """``service.auth.allowed_origins``, or the service's own URL (and localhost's)."""
    s = config.service
    if s.auth.allowed_origins:
        return {o.rstrip("/") for o in s.auth.allowed_origins}
    local = {"localhost", "127.0.0.1"} if s.host in ("127.0.0.1", "localhost") else set()
    return {f"http://{h}:{s.port}" for h in {s.host} | local}


def _path_response(path: ScanPath) -> PathResponse:
    axis = path.axis_c0_mm
    length = float(np.sum(np.linalg.norm(np.diff(axis, axis=0), axis=1))) if len(axis) > 1 else 0.0
    return PathResponse(
        points=len(axis),
        length_mm=length,
        drawn_px=path.drawn_px.tolist(),
        visibility_rect_px=list(path.visibility_rect_px),
    )


def _summary(scan: Scan) -> ScanSummary:
    return ScanSummary(**scan.summary())


def create_app(
    runtime: ServiceRuntime, viser_url: str | None = None, tokens: TokenStore | None = None
) -> FastAPI:
    """The app for one runtime (the caller owns and closes the runtime).

    ``tokens``: who may use it; default ``service.auth.tokens_file``. With ``service.auth``
    disabled every request is an admin's.
    """
    app = FastAPI(title="octscan", version=API_VERSION)
    app.router.route_class = _Route
    config = runtime.config
    auth = config.service.auth
    store = tokens
    if store is None and auth.enabled:
        store = TokenStore(tokens_path(auth.tokens_file))
    lease: ControlLease = runtime.lease
    origins = allowed_origins(config)
    anyone = Principal("local (auth disabled)", Role.ADMIN)
    app.add_middleware(BodyLimit, max_bytes=config.service.max_body_bytes)

    def principal_of(token: str | None) -> Principal | None:
        if not auth.enabled:
            return anyone
        return None if store is None else store.check(token)

    bearer = HTTPBearer(auto_error=False, description="a token from `octscan token add`")

    def need(role: Role) -> Any:
        def dependency(
            request: Request,
            credentials: HTTPAuthorizationCredentials | None = Depends(bearer),  # noqa: B008
        ) -> Principal:
            token = credentials.credentials if credentials is not None else None
            who = principal_of(token or _bearer(request.headers, request.cookies))
            if who is None:
                raise HTTPException(
                    401, "missing or unknown token (Authorization: Bearer <token>)",
                    headers={"WWW-Authenticate": "Bearer"},
                )  # fmt: skip
            if who.role < role:
                have, want = who.role.name.lower(), role.name.lower()
                raise HTTPException(403, f"{who.name!r} is a {have}: this needs {want}")
            return who

        return Depends(dependency)

    viewer, operator, admin = need(Role.VIEWER), need(Role.OPERATOR), need(Role.ADMIN)

    def controlling(who: Principal = operator) -> Principal:
        lease.require(who)
        return who

    control = Depends(controlling)

    @app.exception_handler(LeaseRefused)
    async def _lease(_request: Request, exc: LeaseRefused) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes each bad input back, and a NaN in it is not JSON (500).
        errors = [
            {k: v for k, v in e.items() if k in ("type", "loc", "msg")} for e in exc.errors()
        ]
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

    @app.post("/api/login")
    def login(body: LoginRequest, response: Response) -> dict[str, Any]:
        """Check a token and keep it in an HttpOnly cookie (the console's login)."""
        who = principal_of(body.token)
        if who is None:
            raise HTTPException(401, "unknown token")
        response.set_cookie(TOKEN_COOKIE, body.token, httponly=True, samesite="strict")
        return {"name": who.name, "role": who.role.name.lower()}

    @app.post("/api/logout")
    def logout(response: Response) -> dict[str, Any]:
        response.delete_cookie(TOKEN_COOKIE)
        return {"logged_out": True}

    @app.get("/api/whoami")
    def whoami(who: Principal = viewer) -> dict[str, Any]:
        return {"name": who.name, "role": who.role.name.lower(), "lease": lease.state()}

    @app.get("/api/lease")
    def get_lease(_: Principal = viewer) -> dict[str, Any]:
        """Who holds the control lease, and how old its enable signal is."""
        return lease.state()

    @app.post("/api/lease")
    def take_lease(body: LeaseRequest | None = None, who: Principal = operator) -> dict[str, Any]:
        """Take the control lease (409 if another holds it, unless ``takeover``)."""
        b = body or LeaseRequest()
        before = lease.holder()
        state = lease.acquire(who, takeover=b.takeover, deadman=b.deadman)
        if before is not None and before != who.name:
            runtime.lease_lost(f"control taken over by {who.name!r} from {before!r}")
        runtime.event("lease", f"control lease taken by {who.name!r}")
        return state

    @app.delete("/api/lease")
    def drop_lease(who: Principal = operator) -> dict[str, Any]:
        held = lease.holder() == who.name
        state = lease.release(who)
        if held:
            runtime.lease_lost(f"control lease released by {who.name!r}")
        return state

    @app.get("/api/config")
    def get_config(_: Principal = admin) -> dict[str, Any]:
        """The service's effective configuration (admin)."""
        return dict(config.model_dump(mode="json"))

    @app.get("/api/status", response_model=ServiceStatus)
    def status(_: Principal = viewer) -> ServiceStatus:
        scan = runtime.active()
        return ServiceStatus(
            api_version=API_VERSION,
            perception_mode=runtime.config.perception.mode,
            bridge=BridgeInfo(**_finite(runtime.bridge_state())),
            scan=None if scan is None else _summary(scan),
            path_set=runtime.current_path() is not None,
            loop_hz=runtime.loop_rate_hz(),
            telemetry=runtime.telemetry.get()[1],
            events=runtime.events[-20:],
            estop_engaged=runtime.estop_engaged(),
            fault_latched=runtime.latched(),
            camera_rate_hz=config.twin.camera_rate_hz,
            oct_rate_hz=config.twin.oct_rate_hz,
            frame_size_px=[config.camera.width_px, config.camera.height_px],
            default_visibility_rect_px=list(config.control.visibility_rect_px),
        )

    @app.post("/api/estop")
    def estop(body: EStopRequest | None = None, who: Principal = viewer) -> dict[str, Any]:
        """Stop the robot at once (the bridge latches its E-stop); a running scan ends in fault."""
        runtime.estop(f"{(body or EStopRequest()).reason} ({who.name})")
        return {"estop_engaged": True}

    @app.post("/api/estop/reset")
    def estop_reset(_: Principal = control) -> dict[str, Any]:
        """Release the E-stop; nothing moves until a new scan starts."""
        runtime.estop_reset()
        return {"estop_engaged": runtime.estop_engaged()}

    @app.post("/api/fault/ack")
    def fault_ack(who: Principal = control) -> dict[str, Any]:
        """Acknowledge latched faults (the service's and the bridge's).

        Nothing moves after it until a new scan starts.
        """
        return runtime.acknowledge(who.name)

    @app.get("/api/streams")
    def streams(_: Principal = viewer) -> dict[str, Any]:
        """Each bridge stream as the service sees it: received, rate [Hz], age [s], rejected."""
        return runtime.stream_stats()

    @app.get("/api/events")
    def events(
        since: int = Query(0, ge=0, description="only events numbered above this"),
        _: Principal = viewer,
    ) -> list[dict[str, Any]]:
        """The service's events (scan, bridge, gap, fault, E-stop), oldest first, numbered."""
        return runtime.events_since(since)

    @app.post("/api/path", response_model=PathResponse)
    def set_path(body: PathRequest, _: Principal = control) -> PathResponse:
        options = [] if body.options is None else body.options.overrides()
        return _path_response(
            runtime.set_path(body.image_points, body.preset, body.visibility_rect_px, options)
        )

    @app.post("/api/path/check")
    def check(body: PathRequest | None = None, _: Principal = operator) -> dict[str, Any]:
        """Which stretches of a path the model reaches within the joint and visibility limits.

        A dry run of the controller on the ideal model from the current configuration, faster
        than real time; the body's path, or the one set (no body). Stretches carry the reason.
        """
        if body is not None and (body.image_points is not None or body.preset is not None):
            path = runtime.preview_path(body.image_points, body.preset, body.visibility_rect_px)
        else:
            current = runtime.current_path()
            if current is None:
                raise HTTPException(404, "no path set and none in the body")
            path = current
        return runtime.check(path)

    @app.get("/api/path", response_model=PathResponse)
    def get_path(_: Principal = viewer) -> PathResponse:
        path = runtime.current_path()
        if path is None:
            raise HTTPException(404, "no path set")
        return _path_response(path)

    @app.post("/api/scan/start", response_model=ScanSummary)
    def start(_: Principal = control) -> ScanSummary:
        return _summary(runtime.start())

    @app.post("/api/scan/pause", response_model=ScanSummary)
    def pause(_: Principal = viewer) -> ScanSummary:
        return _summary(runtime.pause())

    @app.post("/api/scan/resume", response_model=ScanSummary)
    def resume(_: Principal = control) -> ScanSummary:
        return _summary(runtime.resume())

    @app.post("/api/scan/abort", response_model=ScanSummary)
    def abort(_: Principal = control) -> ScanSummary:
        return _summary(runtime.abort())

    @app.get("/api/scans", response_model=list[ScanSummary])
    def scans(_: Principal = viewer) -> list[ScanSummary]:
        return [_summary(s) for s in runtime.scans()]

    @app.get("/api/scans/{scan_id}", response_model=ScanSummary)
    def scan(scan_id: str, _: Principal = viewer) -> ScanSummary:
        return _summary(runtime.scan(scan_id))

    @app.get("/api/scans/{scan_id}/metrics")
    def metrics(scan_id: str, _: Principal = viewer) -> dict[str, Any]:
        s = runtime.scan(scan_id)
        if s.metrics is None:
            raise HTTPException(409, f"scan {scan_id} has no metrics yet (state {s.state.value})")
        return s.metrics

    def _file(scan_id: str, *parts: str) -> Path:
        scan = runtime.scan(scan_id)
        # An ended scan's recording is closed and its files written just after its end is said:
        # wait for that (a moment) rather than serve half a file.
        if scan.files_ready is not None and not scan.files_ready.wait(FILES_WAIT_S):
            raise HTTPException(503, f"scan {scan_id}'s files are still being written")
        path = scan.directory.joinpath(*parts)
        if not path.is_file():
            raise HTTPException(404, f"scan {scan_id} has no {'/'.join(parts)} (yet)")
        return path

    @app.get("/api/scans/{scan_id}/recording")
    def recording(scan_id: str, _: Principal = viewer) -> FileResponse:
        return FileResponse(_file(scan_id, "scan.mcap"), media_type="application/octet-stream",
                            filename=f"octscan-{scan_id}.mcap")  # fmt: skip

    @app.get("/api/scans/{scan_id}/along_path.png")
    def along_path(scan_id: str, _: Principal = viewer) -> Response:
        """The along-path OCT image of the scan so far (flattened: depth below the surface).

        204 while the scan has no tracking B-scan yet (the console polls it as the scan goes).
        """
        png = runtime.along_path_png(scan_id)
        if png is None:
            return Response(status_code=204, headers={"cache-control": "no-store"})
        return Response(png, media_type="image/png", headers={"cache-control": "no-store"})

    @app.get("/api/scans/{scan_id}/report")
    def report(scan_id: str, _: Principal = viewer) -> dict[str, Any]:
        return dict(json.loads(_file(scan_id, "report", "report.json").read_text()))

    @app.get("/api/scans/{scan_id}/report/{name}")
    def report_file(scan_id: str, name: str, _: Principal = viewer) -> FileResponse:
        if "/" in name or name.startswith("."):
            raise HTTPException(404, "no such report file")
        return FileResponse(_file(scan_id, "report", name))

    @app.get("/api/viewer")
    def viewer_url_of(_: Principal = viewer) -> dict[str, str | None]:
        """Where the 3D view (viser) is served."""
        return {"url": viser_url}

    async def admit(ws: WebSocket) -> Principal | None:
        """Accept a WebSocket, then check its Origin and token; close with 1008 if they fail.

        CORS does not cover WebSockets: a page of any origin may open one with the user's
        cookie, hence the Origin allow-list (a client that is not a browser sends none).
        """
        await ws.accept()
        origin = ws.headers.get("origin")
        if origin is not None and origin.rstrip("/") not in origins:
            await ws.close(WS_POLICY_VIOLATION, f"origin {origin} is not allowed")
            return None
        who = principal_of(_bearer(ws.headers, ws.cookies, ws.query_params))
        if who is None:
            await ws.close(WS_POLICY_VIOLATION, "missing or unknown token")
            return None
        return who

    @app.websocket("/ws/enable")
    async def ws_enable(ws: WebSocket) -> None:
        """The console's dead-man signal: any text message renews the holder's enable."""
        who = await admit(ws)
        if who is None:
            return
        try:
            while True:
                text = await ws.receive_text()
                if len(text) > config.service.max_ws_message_bytes:
                    await ws.close(WS_TOO_BIG, "message too big")
                    return
                held = lease.enable(who)
                await ws.send_text("1" if held else "0")
        except (WebSocketDisconnect, RuntimeError):
            return

    @app.websocket("/ws/telemetry")
    async def ws_telemetry(ws: WebSocket) -> None:
        if await admit(ws) is None:
            return
        version = 0
        try:
            while True:
                version, value = await runtime.telemetry.newer(version)
                await ws.send_text(json.dumps(value))
        except (WebSocketDisconnect, RuntimeError):
            return

    async def stream_newest(ws: WebSocket, cache: Any, pack: Any) -> None:
        """Send each newest message of a bridge stream once, as ``pack(message)`` bytes."""
        if await admit(ws) is None:
            return
        taker = NewestTaker(cache)
        try:
            while cache is not None:
                message = taker.take()
                if message is None:
                    await asyncio.sleep(POLL_S)
                    continue
                await ws.send_bytes(pack(message))
        except (WebSocketDisconnect, RuntimeError):
            return

    def pack_frame(frame: Any) -> bytes:
        header = {
            "seq": frame.header.seq,
            "stamp_ns": frame.header.stamp_ns,
            "width_px": frame.width_px,
            "height_px": frame.height_px,
            "overlay": runtime.overlay.get()[1],
        }
        return _pack(header, frame.data if frame.encoding == "jpeg" else _jpeg_of_frame(frame))

    encoded: dict[str, Any] = {"seq": -1, "jpeg": b""}
    """The newest B-scan's JPEG, encoded once for every viewer."""

    def pack_bscan(scan: Any) -> bytes:
        if encoded["seq"] != scan.header.seq:
            ok, jpeg = cv2.imencode(".jpg", decode_bscan(scan), [cv2.IMWRITE_JPEG_QUALITY, 85])
            encoded["seq"], encoded["jpeg"] = scan.header.seq, jpeg.tobytes() if ok else b""
        header = {"seq": scan.header.seq, "stamp_ns": scan.header.stamp_ns,
                  "a_lines": scan.a_lines, "depth_samples": scan.depth_samples,
                  "start_radius_mm": scan.start_radius_mm,
                  "depth_pixel_mm": scan.depth_pixel_mm}  # fmt: skip
        return _pack(header, bytes(encoded["jpeg"]))

    @app.websocket("/ws/frames")
    async def ws_frames(ws: WebSocket) -> None:
        await stream_newest(ws, runtime.client.frames, pack_frame)

    @app.websocket("/ws/bscans")
    async def ws_bscans(ws: WebSocket) -> None:
        await stream_newest(ws, runtime.client.bscans, pack_bscan)

    _mount_console(app, console_dir(config.service.console_dir))
    return app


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


class _Request(Request):
    """A request whose JSON body is parsed with the garbage collector paused.

    A large body (a path of 100 000 points: 200 000 small objects) would otherwise trigger full
    collections over the service's whole heap while it is parsed: 300 ms and more on the
    running service, against 17 ms without (bench/bench_bad_input.py). Parsing makes no cycles,
    so nothing is left for the collector to find.
    """

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            enabled = gc.isenabled()
            gc.disable()
            try:
                self._json = json.loads(body)
            finally:
                if enabled:
                    gc.enable()
        return self._json


class _Route(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            return await handler(_Request(request.scope, request.receive))

        return route_handler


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


def _pack(header: dict[str, Any], payload: bytes) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<I", len(text)) + text + payload


def unpack(message: bytes) -> tuple[dict[str, Any], bytes]:
    """Split a ``/ws/frames`` or ``/ws/bscans`` message into its header and image bytes."""
    (n,) = struct.unpack_from("<I", message)
    return json.loads(message[4 : 4 + n]), message[4 + n :]


def _jpeg_of_frame(frame: Any) -> bytes:
    from octscan.perception.estimator import decode_frame

    ok, buf = cv2.imencode(".jpg", decode_frame(frame), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes() if ok else b""


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}
