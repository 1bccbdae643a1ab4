"""Typed Python views of the protocol's messages (shared/octscan_msgs/msg/*.msg).

One dataclass per ``.msg`` file, fields in the file's order and named as there; the codec
(:mod:`octscan.bridge.cdr`) checks at import that the two agree, so a schema change that is not
mirrored here fails at once. Python types: integers and floats as ``int``/``float``, fixed and
unbounded numeric arrays as float64 numpy arrays, ``uint8[]`` as ``bytes``, ``string[]`` as a
tuple of ``str``, nested messages as their dataclass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from octscan.types import FloatArray

PROTOCOL_VERSION = 1
"""The major version spoken here (``Envelope.PROTOCOL_VERSION``; the ``v1`` of the keys)."""
PROTOCOL_MINOR = 2


def _zeros(n: int) -> FloatArray:
    return np.zeros(n)


@dataclass(eq=False)
class Envelope:
    """The header of every message: version, per-key sequence number, sender time [ns]."""

    MSG: ClassVar[str] = "Envelope"
    PROTOCOL_VERSION: ClassVar[int] = PROTOCOL_VERSION
    protocol_version: int = PROTOCOL_VERSION
    protocol_minor: int = PROTOCOL_MINOR
    seq: int = 0
    stamp_ns: int = 0


@dataclass(eq=False)
class JointCommand:
    """Position targets x = [rotation_rad, bending_tendon_mm, insertion_mm, q_c1_mm, q_c2_mm]."""

    MSG: ClassVar[str] = "JointCommand"
    header: Envelope = field(default_factory=Envelope)
    position: FloatArray = field(default_factory=lambda: _zeros(5))
    velocity_limit: FloatArray = field(default_factory=lambda: _zeros(5))


@dataclass(eq=False)
class JointState:
    """Measured joints (motor side), their speed and the target being tracked."""

    MSG: ClassVar[str] = "JointState"
    MOTION_FOLLOWING: ClassVar[int] = 0
    MOTION_HOLDING: ClassVar[int] = 1
    MOTION_STOPPED: ClassVar[int] = 2
    header: Envelope = field(default_factory=Envelope)
    position: FloatArray = field(default_factory=lambda: _zeros(5))
    velocity: FloatArray = field(default_factory=lambda: _zeros(5))
    target: FloatArray = field(default_factory=lambda: _zeros(5))
    last_command_seq: int = -1
    motion: int = 0


@dataclass(eq=False)
class EndoscopeFrame:
    """One endoscope image, encoded, with the calibrated intrinsics it was taken with."""

    MSG: ClassVar[str] = "EndoscopeFrame"
    header: Envelope = field(default_factory=Envelope)
    encoding: str = "jpeg"
    width_px: int = 0
    height_px: int = 0
    fx_px: float = 0.0
    fy_px: float = 0.0
    cx_px: float = 0.0
    cy_px: float = 0.0
    distortion: FloatArray = field(default_factory=lambda: _zeros(5))
    data: bytes = b""


@dataclass(eq=False)
class BScan:
    """One radial B-scan: rows are depth, columns A-lines."""

    MSG: ClassVar[str] = "BScan"
    header: Envelope = field(default_factory=Envelope)
    encoding: str = "mono8"
    a_lines: int = 0
    depth_samples: int = 0
    start_radius_mm: float = 0.0
    depth_pixel_mm: float = 0.0
    data: bytes = b""


@dataclass(eq=False)
class Heartbeat:
    MSG: ClassVar[str] = "Heartbeat"
    header: Envelope = field(default_factory=Envelope)
    sender: str = ""
    period_s: float = 0.0


@dataclass(eq=False)
class EStop:
    MSG: ClassVar[str] = "EStop"
    header: Envelope = field(default_factory=Envelope)
    engage: bool = True
    reason: str = ""


@dataclass(eq=False)
class Hold:
    """Stop following on purpose (minor 1): hold without a fault, no watchdog until a command."""

    MSG: ClassVar[str] = "Hold"
    header: Envelope = field(default_factory=Envelope)
    reason: str = ""


@dataclass(eq=False)
class FaultAck:
    """An operator's acknowledgement of latched faults (minor 1); ``code`` "" clears them all."""

    MSG: ClassVar[str] = "FaultAck"
    header: Envelope = field(default_factory=Envelope)
    code: str = ""
    operator: str = ""


@dataclass(eq=False)
class BridgeStatus:
    """The bridge's state, health and rejection counters."""

    MSG: ClassVar[str] = "BridgeStatus"
    STATE_OK: ClassVar[int] = 0
    STATE_HOLDING: ClassVar[int] = 1
    STATE_ESTOP: ClassVar[int] = 2
    STATE_FAULT: ClassVar[int] = 3
    header: Envelope = field(default_factory=Envelope)
    bridge_name: str = ""
    time_mode: str = "realtime"
    state: int = 0
    backend_alive: bool = False
    sim_time_ns: int = 0
    commands_accepted: int = 0
    rejected_malformed: int = 0
    rejected_version: int = 0
    rejected_nonfinite: int = 0
    rejected_estop: int = 0
    rejected_stale: int = 0
    clamped_to_limits: int = 0
    watchdog_trips: int = 0
    joint_loop_hz: float = 0.0
    camera_hz: float = 0.0
    oct_hz: float = 0.0
    active_faults: tuple[str, ...] = ()


@dataclass(eq=False)
class Fault:
    MSG: ClassVar[str] = "Fault"
    SEVERITY_INFO: ClassVar[int] = 0
    SEVERITY_WARNING: ClassVar[int] = 1
    SEVERITY_ERROR: ClassVar[int] = 2
    header: Envelope = field(default_factory=Envelope)
    code: str = ""
    severity: int = 0
    active: bool = True
    message: str = ""


@dataclass(eq=False)
class GroundTruth:
    """The twin's true state (sim only; never used by the controller)."""

    MSG: ClassVar[str] = "GroundTruth"
    header: Envelope = field(default_factory=Envelope)
    q_true: FloatArray = field(default_factory=lambda: _zeros(5))
    probe_position_c0_mm: FloatArray = field(default_factory=lambda: _zeros(3))
    probe_rotation_c0: FloatArray = field(default_factory=lambda: np.eye(3).ravel())
    camera_position_c0_mm: FloatArray = field(default_factory=lambda: _zeros(3))
    tissue_normal_c0: FloatArray = field(default_factory=lambda: _zeros(3))
    tissue_point_c0_mm: FloatArray = field(default_factory=lambda: _zeros(3))
    gap_mm: float = 0.0
    penetration_mm: float = 0.0
    contact_state: int = 1
    marker_uv_px: FloatArray = field(default_factory=lambda: _zeros(4))
    marker_visible_fraction: FloatArray = field(default_factory=lambda: _zeros(2))
    frame_seq: int = 0
    bscan_seq: int = 0


@dataclass(eq=False)
class SimStepRequest:
    MSG: ClassVar[str] = "SimStepRequest"
    header: Envelope = field(default_factory=Envelope)
    advance_ns: int = 0
    after_command_seq: int = -1


@dataclass(eq=False)
class SimStepReply:
    MSG: ClassVar[str] = "SimStepReply"
    header: Envelope = field(default_factory=Envelope)
    ok: bool = True
    error: str = ""
    sim_time_ns: int = 0
    joint_state_seq: int = 0
    frame_seq: int = 0
    bscan_seq: int = 0
    truth_seq: int = 0
    frames_published: int = 0
    bscans_published: int = 0


Message = (
    Envelope
    | JointCommand
    | JointState
    | EndoscopeFrame
    | BScan
    | Heartbeat
    | EStop
    | Hold
    | FaultAck
    | BridgeStatus
    | Fault
    | GroundTruth
    | SimStepRequest
    | SimStepReply
)

MESSAGE_TYPES: dict[str, type] = {
    cls.MSG: cls
    for cls in (
        Envelope,
        JointCommand,
        JointState,
        EndoscopeFrame,
        BScan,
        Heartbeat,
        EStop,
        Hold,
        FaultAck,
        BridgeStatus,
        Fault,
        GroundTruth,
        SimStepRequest,
        SimStepReply,
    )
}
"""Dataclass of each ``.msg`` name."""
