"""The service's wire types: request bodies, responses, and what the streams carry (pydantic).

Request bodies refuse unknown keys (:class:`_Body`). :class:`Telemetry`, :class:`Overlay` and
:class:`Event` describe the JSON the controller publishes (``/ws/telemetry``, the ``overlay`` of
each ``/ws/frames`` header, ``GET /api/events``); their fields' docstrings are their descriptions
(the console's TypeScript types are generated from them).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, field_validator

from octscan.config import ETA_MAX_MM, WEIGHT_MAX
from octscan.scan.result import TIMELINE_COLUMNS
from octscan.scan.scan_path import PRESETS
from octscan.states import ScanState

API_VERSION = "1"


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _bounded(low: float | None, high: float, description: str, low_open: bool = True) -> Any:
    """An optional finite number within the config's own bounds (:mod:`octscan.config`)."""
    if low is None:
        return Field(None, le=high, allow_inf_nan=False, description=description)
    if low_open:
        return Field(None, gt=low, le=high, allow_inf_nan=False, description=description)
    return Field(None, ge=low, le=high, allow_inf_nan=False, description=description)


class ScanWeights(_Body):
    """chi of eq. (6) for this scan: only these five names (any other key is refused)."""

    orientation: float | None = _bounded(0.0, WEIGHT_MAX, "chi_o", low_open=False)
    image: float | None = _bounded(0.0, WEIGHT_MAX, "chi_i", low_open=False)
    depth: float | None = _bounded(0.0, WEIGHT_MAX, "chi_d", low_open=False)
    camera: float | None = _bounded(0.0, WEIGHT_MAX, "chi_c", low_open=False)
    regularization: float | None = _bounded(0.0, WEIGHT_MAX, "the regularization weight")


class ScanOptions(_Body):
    """Controller options for the scan of this path (the config's values where absent).

    An allow-list: each field maps to one config key, with the config's own bounds; no name or
    value of a request becomes part of an override's key.
    """

    use_thresholds: bool | None = Field(None, description="control.use_thresholds (Algorithm 1)")
    orientation_threshold: float | None = _bounded(0.0, 10.0, "e_o,t")
    image_threshold_px: float | None = _bounded(0.0, 1000.0, "e_i,t [px]")
    max_steps: int | None = Field(None, ge=1, le=100000, description="control.max_steps")
    stall_timeout_s: float | None = _bounded(0.0, 600.0, "control.stall_timeout_s [s]")
    near_mm: float | None = _bounded(0.0, ETA_MAX_MM, "eta_2 [mm per step]")
    contact_mm: float | None = Field(None, ge=-ETA_MAX_MM, lt=0, allow_inf_nan=False,
                                     description="eta_3 [mm per step]")  # fmt: skip
    weights: ScanWeights | None = Field(
        None, description="control.weights: orientation, image, depth, camera, regularization"
    )

    def overrides(self) -> list[str]:
        """The options as config overrides (``--set`` syntax)."""
        keys = {
            "use_thresholds": "control.use_thresholds",
            "orientation_threshold": "control.orientation_threshold",
            "image_threshold_px": "control.image_threshold_px",
            "max_steps": "control.max_steps",
            "stall_timeout_s": "control.stall_timeout_s",
            "near_mm": "control.eta.near_mm",
            "contact_mm": "control.eta.contact_mm",
        }
        out = [f"{key}={json.dumps(getattr(self, name))}" for name, key in keys.items()
               if getattr(self, name) is not None]  # fmt: skip
        if self.weights is not None:
            for name in ScanWeights.model_fields:
                value = getattr(self.weights, name)
                if value is not None:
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


class EStopRequest(_Body):
    reason: str = Field("E-stop pressed by the operator", max_length=200)


class LeaseRequest(_Body):
    takeover: bool = Field(False, description="take the lease from whoever holds it")
    deadman: bool = Field(
        False, description="a console: pause the scan when its enable signal (/ws/enable) stops"
    )


class LoginRequest(_Body):
    token: str = Field(..., min_length=1, max_length=200)


class PathResponse(BaseModel):
    points: int
    """Desired points after resampling along the tissue."""
    length_mm: float
    drawn_px: list[list[float]]
    visibility_rect_px: list[float]
    current_px: list[list[float]] | None = None
    """The path's points (on the tissue, F_c0) where they lie in the current endoscope image
    [px], projected at the measured configuration; null without a joint state yet."""


class ScanSummary(BaseModel):
    id: str
    state: ScanState
    reason: str
    started_at_s: float
    ended_at_s: float | None
    path_points: int
    steps: int
    k: int
    report: str = "none"
    """The report: ``pending`` (an ended scan's report being written), ``written``, ``failed``,
    ``none`` (a running scan, or one that took no step)."""


class HomeStatus(BaseModel):
    """The last motion home (``POST /api/home``): lift off the tissue, then to q_initial."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    state: str
    """``starting``, ``lifting``, ``returning``, ``settling`` (moving); ``done`` (at q_initial)
    or ``stopped`` (E-stop, the lease lost, the bridge lost, not arrived in time) at the end."""
    reason: str
    """How it ended, in words ('' while moving)."""
    started_at_s: float
    ended_at_s: float | None
    steps: int
    """Commands sent so far, one per sensor period."""
    steps_left: int | None
    """Commands still to send (null before the motion is planned)."""
    q_start: list[float] | None
    """The measured configuration it started from [rad, rad, mm, mm, mm]."""
    q_target: list[float] | None
    """``robot.q_initial``."""
    q_error: list[float] | None
    """|q measured - q_initial| per joint at the end (null while moving)."""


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


class Event(BaseModel):
    """One entry of the service's event log (scan, bridge, gap, fault, E-stop, lease)."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    n: int
    """The event's number in this run of the controller, increasing from 1."""
    time_s: float
    """When it happened: wall-clock time [s since the Unix epoch]."""
    kind: str
    """What it is about: ``scan``, ``bridge``, ``gap``, ``fault``, ``estop``, ``lease``, ``path``,
    ``alarm``, ``error``, ``markers``, ``penetration``, ``home``."""
    text: str
    """Plain words for the operator."""


def _nullable(component: str) -> dict[str, Any]:
    """The JSON schema "this component or null" (the component: :mod:`octscan.service.openapi`).

    For the fields passed on as they come (a dict, not validated on the way out), so that the
    OpenAPI document still says what they hold.
    """
    return {"anyOf": [{"$ref": f"#/components/schemas/{component}"}, {"type": "null"}]}


_Latched = Annotated[dict[str, Any] | None, WithJsonSchema(_nullable("FaultLatched"))]
"""What the controller latched, passed on as it comes: a :class:`FaultLatched` or null."""


class ServiceStatus(BaseModel):
    api_version: str
    perception_mode: str
    bridge: BridgeInfo
    scan: ScanSummary | None
    path_set: bool
    loop_hz: float
    telemetry: Annotated[dict[str, Any] | None, WithJsonSchema(_nullable("Telemetry"))]
    """The newest ``/ws/telemetry`` message (passed on as the controller published it)."""
    events: list[Event]
    estop_engaged: bool
    fault_latched: _Latched = None
    """What an operator must acknowledge (POST /api/fault/ack) before the next scan:
    ``service`` (the service's own latch, e.g. the bridge lost mid-scan) and ``bridge`` (the
    bridge's latched faults, e.g. command_timeout); None when nothing is latched."""
    camera_rate_hz: float
    oct_rate_hz: float
    frame_size_px: list[int]
    """[width, height] of the endoscope frames."""
    default_visibility_rect_px: list[float]
    """control.visibility_rect_px: the rectangle a path gets when it names none."""
    controller_connected: bool = True
    """The web process hears the controller (``octscan controller``): its liveliness and state."""
    home: HomeStatus | None = None
    """The last motion home (``POST /api/home``); null before the first."""


class ServiceLatch(BaseModel):
    """The service's own latched fault (e.g. the bridge lost mid-scan)."""

    model_config = ConfigDict(extra="allow", use_attribute_docstrings=True)

    code: str
    """What latched it, e.g. ``bridge_lost``."""
    reason: str
    """Plain words."""
    scan_id: str | None = None
    """The scan it ended."""
    time_s: float | None = None
    """When it latched [s since the Unix epoch]."""


class FaultLatched(BaseModel):
    """What an operator must acknowledge before the next scan (``POST /api/fault/ack``)."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    service: ServiceLatch | None
    """The service's own latch; null when none."""
    bridge: list[str]
    """The bridge's latched fault codes (e.g. ``command_timeout``)."""


class Thresholds(BaseModel):
    """Algorithm 1's thresholds of the running scan."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    orientation: float
    """e_o,t: the orientation error |n^T m| below which a point may count as reached
    (dimensionless)."""
    image_px: float
    """e_i,t: the image error below which a point may count as reached [px]."""


TIMELINE_VALUE: dict[str, Any] = {
    "anyOf": [{"type": "number"}, {"type": "string"}, {"type": "boolean"}, {"type": "null"}]
}
"""The schema of a timeline column the telemetry does not name itself (a number mostly)."""


def _timeline_keys(schema: dict[str, Any], _model: type) -> None:
    """Telemetry's schema names every key it carries: its own and the timeline's, no other."""
    properties = schema.setdefault("properties", {})
    for name in TIMELINE_COLUMNS:
        if name not in properties:
            properties[name] = {
                **TIMELINE_VALUE,
                "description": f"*scan* (timeline): the step's {name} "
                "(octscan.scan.result.TIMELINE_COLUMNS).",
            }
    schema["additionalProperties"] = False


class Telemetry(BaseModel):
    """One message of ``/ws/telemetry`` (and ``ServiceStatus.telemetry``).

    One control step, or one idle or paused period. The fields marked *scan* come only while a
    scan runs, those marked *idle* only without one; a scan's step also carries its row of the
    per-step timeline (:data:`~octscan.scan.result.TIMELINE_COLUMNS`), of which the console's
    are named here and the rest pass as extra keys. Non-finite numbers are null.
    """

    model_config = ConfigDict(
        extra="allow", use_attribute_docstrings=True, json_schema_extra=_timeline_keys
    )

    time_s: float
    """When the controller published it: wall-clock time [s since the Unix epoch]."""
    scan_id: str | None
    """The running scan's id; null when idle."""
    mode: Literal["idle", "homing"] | ScanState
    """``idle``, ``homing`` (``POST /api/home`` moving), or the scan's state: ``starting``,
    ``positioning``, ``tracking``, ``paused``, ``done``, ``aborted``, ``fault``, ``stalled``."""
    bridge_alive: bool
    """The controller hears the robot bridge (its heartbeat)."""
    q: list[float] | None
    """The configuration [alpha rad, beta rad, d mm, qx mm, qy mm]: commanded (scan), or
    measured (idle; null before the first joint state)."""
    loop_hz: float
    """Control steps in the last second [Hz]."""
    why_still: str | None = None
    """Plain words: why the probe does not move now; null while it moves."""
    fault_latched: FaultLatched | None = None
    """Latched faults to acknowledge before the next scan (``service``: the service's latch or
    null, ``bridge``: the bridge's fault codes); null when none."""
    estop_engaged: bool | None = None
    """*idle*: the E-stop is engaged."""
    scan_state: ScanState | None = None
    """*idle*: the last scan's state (how it ended); null before the first scan."""
    scan_reason: str | None = None
    """*idle*: why the last scan ended as it did."""
    last_scan_id: str | None = None
    """*idle*: the last scan's id."""
    home: HomeStatus | None = None
    """*idle*: the last motion home (``POST /api/home``); null before the first."""
    k: int | None = None
    """*scan*: the index of the desired path point being tracked (0-based)."""
    path_points: int | None = None
    """*scan*: desired points on the path."""
    q_model: list[float] | None = None
    """*scan*: the estimated configuration (the 3D view), as ``q``."""
    thresholds: Thresholds | None = None
    """*scan*: e_o,t and e_i,t of Algorithm 1."""
    penetration_mm: float | None = None
    """*scan*: the newest B-scan's penetration estimate from its contact arc [mm]."""
    qp_status: str | None = None
    """*scan*: where the step's increment came from: ``osqp``, ``exact`` (the fallback) or
    ``hold`` (no solution: nothing moved)."""
    solve_ms: float | None = None
    """*scan*: the step's QP solve time [ms]."""
    active_constraints: list[str] | None = None
    """*scan*: the QP's constraints active at its solution."""
    step: int | None = None
    """*scan* (timeline): the step's number."""
    contact_state: Literal[1, 2, 3] | None = None
    """*scan* (timeline): the contact state of Section IV-D: 1 no object, 2 near, 3 contact."""
    eta_mm: float | None = None
    """*scan* (timeline): the step's insertion increment eta [mm per step]."""
    orientation_err: float | None = None
    """*scan* (timeline): the orientation error |n^T m| (dimensionless)."""
    image_err_px: float | None = None
    """*scan* (timeline): the image error between the probe and the desired point [px]."""
    depth_err_mm: float | None = None
    """*scan* (timeline): the depth error along the tissue's normal m [mm]."""
    err3d_mm: float | None = None
    """*scan* (timeline): the 3D distance of the probe from the desired point [mm]."""
    step_ms: float | None = None
    """*scan* (timeline): the step's wall time [ms]."""


class Overlay(BaseModel):
    """What the endoscope view draws over a frame (the ``overlay`` of a ``/ws/frames`` header).

    The path where it lies in the image now, and the probe while a scan runs.
    """

    model_config = ConfigDict(use_attribute_docstrings=True)

    path_px: list[list[float]]
    """The desired path in the current image, [[u, v], ...] [px]."""
    k: int | None
    """The desired point being tracked (index into ``path_px``); null when idle."""
    probe_px: list[float] | None
    """The probe's estimated image position [u, v] [px]; null when idle."""
    covered: list[bool] | None
    """Per desired point: reached already; null when idle."""
    probe_n: list[float] | None = None
    """The probe's sensed direction n (a unit vector); absent when idle."""
    probe_tip_px: list[float] | None = None
    """Where the probe's direction points, 2 mm from the lens, in the image [u, v] [px];
    absent when idle."""
