"""The service's answers that handlers pass on as dicts, and the streams' messages (pydantic).

The routes declare these as their responses in the OpenAPI document without re-validating what
they return (the JSON stays as the controller made it); tests/service/test_api_types.py checks
live answers against them. The streams' messages (:data:`STREAM_MESSAGES`) are no route's
answer: :mod:`octscan.service.openapi` adds them to the document's components, from which the
console's TypeScript types are generated (frontend/src/generated/api.ts).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from octscan.service.schemas import Overlay, ScanSummary, Telemetry

Role = Literal["viewer", "operator", "admin"]
"""Who a token belongs to: what it may do (:class:`octscan.service.access.Role`)."""


class LoginAnswer(BaseModel):
    """``POST /api/login``: whose the token is."""

    name: str
    role: Role


class LogoutAnswer(BaseModel):
    logged_out: bool


class LeaseState(BaseModel):
    """The control lease (``/api/lease``): who holds it and how old its enable signal is."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    holder: str | None
    """The holder's name; null when nobody holds it."""
    holder_id: str | None
    """The holder's identity (its token's, not its name): what "mine" compares."""
    deadman: bool
    """The holder's scan pauses when its enable signal (``/ws/enable``) stops."""
    enable_age_s: float | None
    """Since the holder's last enable message [s]; null when nobody holds the lease."""
    enable_timeout_s: float
    """``service.auth.enable_timeout_s``: the enable's silence that pauses the scan [s]."""
    page_stall_s: float
    """``service.auth.page_stall_s``: a console page frozen this long stops its enable [s]."""


class WhoAmI(BaseModel):
    """``GET /api/whoami``: the caller and the lease."""

    name: str
    id: str
    role: Role
    lease: LeaseState


class EStopAnswer(BaseModel):
    """``POST /api/estop``: engaged at the bridge; what the controller made of it."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    estop_engaged: bool
    controller: bool
    """The controller heard it too (the bridge has it either way)."""
    scan: ScanSummary | None
    """The scan that was running, as the controller answered once it had ended it (its state
    final, or still ending past the controller's wait); null if none was."""


class Health(BaseModel):
    """``GET /healthz``: the web process answers (liveness only: no token, no data)."""

    status: Literal["ok"] = "ok"


class EStopState(BaseModel):
    """``POST /api/estop/reset``: whether the E-stop is still engaged."""

    estop_engaged: bool


class FaultAck(BaseModel):
    """``POST /api/fault/ack``: the fault codes cleared."""

    cleared: list[str]


class StreamInfo(BaseModel):
    """One bridge stream as the service sees it (``GET /api/streams``: a map key -> this)."""

    model_config = ConfigDict(extra="allow", use_attribute_docstrings=True)

    key: str
    """The zenoh key."""
    received: int
    rejected_malformed: int
    rejected_version: int
    rate_hz: float
    """Messages over the last rate window [Hz]."""
    age_s: float | None
    """Since the newest message [s]; null before the first."""
    last_seq: int
    rejected_stale: int = 0


class PathCheckStretch(BaseModel):
    """Desired points ``first``..``last`` (inclusive) with one verdict."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    first: int
    last: int
    reachable: bool
    reason: str
    """'' when reachable."""


class PathCheckAnswer(BaseModel):
    """``POST /api/path/check`` (:class:`octscan.scan.path_check.PathCheck` as JSON)."""

    model_config = ConfigDict(extra="allow", use_attribute_docstrings=True)

    stretches: list[PathCheckStretch]
    """Cover the path's points exactly once, in order."""
    reachable_fraction: float
    """Reachable points over all points."""
    steps: int
    """Controller steps of the dry run."""
    wall_time_s: float
    """How long the check took on the wall clock [s]."""
    real_time_s: float
    """How long the same steps take on the robot [s]."""
    per_point: list[dict[str, Any]] = []
    """One entry per desired point, in order (the dry run's view of it)."""
    reconfigurations: int = 0
    """Lift-and-reconfigures the dry run planned at a visibility edge."""
    points_px: list[list[float]]
    """The desired points in the current endoscope image [[u, v], ...] [px]."""


class ViewerUrl(BaseModel):
    """``GET /api/viewer``: where the 3D view is (null: not running)."""

    url: str | None


# The streams' messages (not REST answers: the OpenAPI document carries them as components,
# :mod:`octscan.service.openapi`).


class FrameHeader(BaseModel):
    """The JSON header of a ``/ws/frames`` message: ``[4-byte LE n][n bytes header][JPEG]``."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    seq: int
    """The frame's sequence number at the bridge."""
    stamp_ns: int
    """Its capture stamp [ns]."""
    width_px: int
    height_px: int
    overlay: Overlay | None
    """What to draw over it; null before the controller published one."""


class BScanHeader(BaseModel):
    """The JSON header of a ``/ws/bscans`` message (the JPEG: the polar B-scan)."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    seq: int
    stamp_ns: int
    a_lines: int
    """A-lines (image rows) of the B-scan."""
    depth_samples: int
    """Samples along each A-line (image columns)."""
    start_radius_mm: float
    """The radius of the first sample [mm]."""
    depth_pixel_mm: float
    """The depth of one sample [mm]."""


EnableReply = Literal["0", "1"]
"""The service's text answer to each ``/ws/enable`` message: ``1`` the sender holds the lease
(its enable renewed), ``0`` it does not. The console sends any short text (``1``)."""

STREAM_MESSAGES: dict[str, Any] = {
    "Telemetry": Telemetry,
    "FrameHeader": FrameHeader,
    "BScanHeader": BScanHeader,
    "EnableReply": EnableReply,
}
"""The streams' message types, by the component name the OpenAPI document gives them."""
