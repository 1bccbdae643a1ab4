"""Status, configuration, E-stop and faults, streams, events, the path and the scan's controls.

What moves the robot (reset, acknowledge, set a path, start, resume, abort) needs the control
lease; an E-stop and a pause anyone may ask for.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query

from octscan.scan.scan_path import ScanPath
from octscan.service.answers import (
    EStopAnswer,
    EStopState,
    FaultAck,
    Health,
    PathCheckAnswer,
    StreamInfo,
)
from octscan.service.deps import Admin, Controlling, RuntimeDep, Viewer
from octscan.service.routes import _Route, _summary, answers
from octscan.service.schemas import (
    API_VERSION,
    BridgeInfo,
    EStopRequest,
    Event,
    HomeStatus,
    PathRequest,
    PathResponse,
    ScanSummary,
    ServiceStatus,
)
from octscan.service.web import WebRuntime

router = APIRouter(route_class=_Route)


def _path_response(path: ScanPath, runtime: WebRuntime) -> PathResponse:
    axis = path.axis_c0_mm
    length = float(np.sum(np.linalg.norm(np.diff(axis, axis=0), axis=1))) if len(axis) > 1 else 0.0
    return PathResponse(
        points=len(axis),
        length_mm=length,
        drawn_px=path.drawn_px.tolist(),
        visibility_rect_px=list(path.visibility_rect_px),
        current_px=runtime.path_now_px(path),
    )


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


@router.get("/api/config")
def get_config(runtime: RuntimeDep, _: Admin) -> dict[str, Any]:
    """The service's effective configuration (admin)."""
    return dict(runtime.config.model_dump(mode="json"))


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """Liveness for a container's health check: 200 while the web process answers.

    No token and no data (``GET /api/status`` is the status, for a viewer and up): it says
    nothing of the bridge or the controller, which ``/api/status`` reports.
    """
    return Health()


@router.get("/api/status", response_model=ServiceStatus)
def status(runtime: RuntimeDep, _: Viewer) -> ServiceStatus:
    config = runtime.config
    scan = runtime.active()
    return ServiceStatus(
        api_version=API_VERSION,
        perception_mode=runtime.config.perception.mode,
        bridge=BridgeInfo(**_finite(runtime.bridge_state())),
        scan=None if scan is None else _summary(scan),
        path_set=runtime.current_path() is not None,
        loop_hz=runtime.loop_rate_hz(),
        telemetry=runtime.telemetry.get()[1],
        events=runtime.events[-20:],  # dicts, validated as Events
        estop_engaged=runtime.estop_engaged(),
        fault_latched=runtime.latched(),
        camera_rate_hz=config.twin.camera_rate_hz,
        oct_rate_hz=config.twin.oct_rate_hz,
        frame_size_px=[config.camera.width_px, config.camera.height_px],
        default_visibility_rect_px=list(config.control.visibility_rect_px),
        controller_connected=runtime.controller_connected(),
        home=runtime.home_info(),
    )


@router.post("/api/estop", **answers(EStopAnswer))
async def estop(
    runtime: RuntimeDep, who: Viewer, body: EStopRequest | None = None
) -> dict[str, Any]:
    """Stop the robot at once (the bridge latches its E-stop); a running scan ends in fault."""
    # On the event loop, not the thread pool: the fewest hand-offs between threads.
    told = await runtime.estop_async(f"{(body or EStopRequest()).reason} ({who.name})")
    # ``controller``: whether the controller heard it too (the bridge has it either way);
    # ``scan``: the scan that was running, as the controller answered once it had ended it
    # (its state final, or still ending past the controller's wait), null if none was.
    scan = None if told is None else told.get("scan")
    return {"estop_engaged": True, "controller": told is not None, "scan": scan}


@router.post("/api/estop/reset", **answers(EStopState))
def estop_reset(runtime: RuntimeDep, _: Controlling) -> dict[str, Any]:
    """Release the E-stop; nothing moves until a new scan starts."""
    runtime.estop_reset()
    return {"estop_engaged": runtime.estop_engaged()}


@router.post("/api/fault/ack", **answers(FaultAck))
def fault_ack(runtime: RuntimeDep, who: Controlling) -> dict[str, Any]:
    """Acknowledge latched faults (the service's and the bridge's).

    Nothing moves after it until a new scan starts.
    """
    return runtime.acknowledge(who.name)


@router.get("/api/streams", **answers(dict[str, StreamInfo]))
def streams(runtime: RuntimeDep, _: Viewer) -> dict[str, Any]:
    """Each bridge stream as the service sees it: received, rate [Hz], age [s], rejected."""
    return runtime.stream_stats()


@router.get("/api/events", response_model=list[Event])
def events(
    runtime: RuntimeDep,
    _: Viewer,
    since: int = Query(0, ge=0, description="only events numbered above this"),
) -> list[dict[str, Any]]:
    """The service's events (scan, bridge, gap, fault, E-stop), oldest first, numbered."""
    return runtime.events_since(since)


@router.post("/api/path", response_model=PathResponse)
def set_path(runtime: RuntimeDep, body: PathRequest, _: Controlling) -> PathResponse:
    options = [] if body.options is None else body.options.overrides()
    return _path_response(
        runtime.set_path(body.image_points, body.preset, body.visibility_rect_px, options), runtime
    )


@router.post("/api/path/check", **answers(PathCheckAnswer))
def check(runtime: RuntimeDep, who: Controlling, body: PathRequest | None = None) -> dict[str, Any]:
    """Which stretches of a path the model reaches within the joint and visibility limits.

    A dry run of the controller on the ideal model from the current configuration, faster
    than real time; the body's path, or the one set (no body). Stretches carry the reason.
    Bounded work: it needs the control lease, runs in a worker process within
    ``service.path_check_budget_s``, one check at a time per token (429 while one runs).
    """
    if body is not None and (body.image_points is not None or body.preset is not None):
        path = runtime.preview_path(body.image_points, body.preset, body.visibility_rect_px)
    else:
        current = runtime.current_path()
        if current is None:
            raise HTTPException(404, "no path set and none in the body")
        path = current
    return runtime.check(path, who=who.id or who.name)


@router.get("/api/path", response_model=PathResponse)
def get_path(runtime: RuntimeDep, _: Viewer) -> PathResponse:
    path = runtime.current_path()
    if path is None:
        raise HTTPException(404, "no path set")
    return _path_response(path, runtime)


@router.post("/api/scan/start", response_model=ScanSummary)
def start(runtime: RuntimeDep, _: Controlling) -> ScanSummary:
    return _summary(runtime.start())


@router.post("/api/scan/pause", response_model=ScanSummary)
def pause(runtime: RuntimeDep, _: Viewer) -> ScanSummary:
    return _summary(runtime.pause())


@router.post("/api/scan/resume", response_model=ScanSummary)
def resume(runtime: RuntimeDep, _: Controlling) -> ScanSummary:
    return _summary(runtime.resume())


@router.post("/api/scan/abort", response_model=ScanSummary)
def abort(runtime: RuntimeDep, _: Controlling) -> ScanSummary:
    return _summary(runtime.abort())


@router.post("/api/home", response_model=HomeStatus)
def home(runtime: RuntimeDep, _: Controlling) -> HomeStatus:
    """Back to the start configuration: lift off the tissue along m, then to ``robot.q_initial``.

    The way back after a stalled scan or a fault. It needs the control lease and runs on the
    controller's loop, every step within ``robot.dq_max``; the answer comes at once (``GET
    /api/home`` follows it). Refused (409) while a scan runs, with the E-stop engaged or a fault
    latched; an E-stop stops it.
    """
    return HomeStatus(**runtime.home())


@router.get("/api/home", response_model=HomeStatus)
def home_state(runtime: RuntimeDep, _: Viewer) -> HomeStatus:
    """The last motion home: moving, done or stopped (404 before the first)."""
    info = runtime.home_info()
    if info is None:
        raise HTTPException(404, "no motion home yet: POST /api/home")
    return HomeStatus(**info)
