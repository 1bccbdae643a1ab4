"""Zenoh key expressions of the protocol (shared/PROTOCOL.md): the only place they are spelt.

Every key is ``octscan/v<major>/<robot>/<stream>``: the major version in the key means a client
and a bridge of different major versions never exchange data by accident, and ``<robot>`` lets
several robots share one zenoh network. Segments are lower-case letters, digits and ``_`` so that
each key is also a valid ROS 2 topic name (zenoh-plugin-ros2dds maps ``/a/b`` to ``a/b``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from octscan.bridge.messages import PROTOCOL_VERSION

ROBOT_ID_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


@dataclass(frozen=True)
class Stream:
    """One key of the protocol: what travels on it, in which direction, and how."""

    suffix: str
    message: str
    """The ``.msg`` name of the payload."""
    direction: str
    """"backend->bridge", "bridge->backend" or "any->bridge"."""
    reliable: bool
    priority: str
    """zenoh priority name: "real_time", "interactive_high", "data_high", "data" or "background"."""
    drop_when_congested: bool
    rate_hz: float
    """Nominal rate; 0 for events."""
    doc: str

    @property
    def express(self) -> bool:
        """Sent at once, not batched (zenoh's express flag): the real-time streams."""
        return self.priority == "real_time"


STREAMS: tuple[Stream, ...] = (
    Stream("cmd/joints", "JointCommand", "backend->bridge", True, "real_time", False, 50.0,
           "position targets in joint space x"),
    Stream("cmd/estop", "EStop", "any->bridge", True, "real_time", False, 0.0,
           "engage or reset the emergency stop"),
    Stream("cmd/stop", "EStop", "any->bridge", True, "real_time", False, 0.0,
           "minor 2: engage the emergency stop (a watcher's; a reset here is refused)"),
    Stream("cmd/hold", "Hold", "backend->bridge", True, "real_time", False, 0.0,
           "minor 1: stop following on purpose; hold without a fault"),
    Stream("cmd/ack", "FaultAck", "backend->bridge", True, "real_time", False, 0.0,
           "minor 1: an operator acknowledges latched faults"),
    Stream("state/joints", "JointState", "bridge->backend", True, "interactive_high", True, 100.0,
           "measured joints"),
    Stream("camera/frame", "EndoscopeFrame", "bridge->backend", True, "data_high", True, 30.0,
           "endoscope images"),
    Stream("oct/bscan", "BScan", "bridge->backend", True, "data_high", True, 50.0,
           "radial OCT B-scans"),
    Stream("heartbeat/backend", "Heartbeat", "backend->bridge", True, "real_time", True, 50.0,
           "the backend is alive"),
    Stream("heartbeat/bridge", "Heartbeat", "bridge->backend", True, "real_time", True, 50.0,
           "the bridge is alive"),
    Stream("status", "BridgeStatus", "bridge->backend", True, "interactive_high", True, 10.0,
           "state, health and counters"),
    Stream("fault", "Fault", "bridge->backend", True, "interactive_high", False, 0.0,
           "faults raised and cleared"),
    Stream("sim/truth", "GroundTruth", "bridge->backend", True, "data", True, 100.0,
           "digital twin only: the true state"),
    Stream("sim/step", "SimStepRequest", "backend->bridge", True, "real_time", False, 0.0,
           "digital twin, lock-step mode: a zenoh query, replied with SimStepReply"),
)  # fmt: skip

LIVELINESS_BRIDGE = "alive/bridge"
LIVELINESS_BACKEND = "alive/backend"


def validate_robot_id(robot: str) -> str:
    if not ROBOT_ID_PATTERN.match(robot):
        raise ValueError(
            f"robot id {robot!r} must be lower-case letters, digits or '_', starting with a letter"
        )
    return robot


def key(robot: str, suffix: str, version: int = PROTOCOL_VERSION) -> str:
    """``octscan/v1/<robot>/<suffix>``."""
    return f"octscan/v{version}/{validate_robot_id(robot)}/{suffix}"


def any_version_key(robot: str, suffix: str) -> str:
    """The key for every version (``octscan/*/<robot>/<suffix>``), to count foreign versions."""
    return f"octscan/*/{validate_robot_id(robot)}/{suffix}"


def version_of_key(key_expr: str) -> int | None:
    """The major version in a concrete key (``octscan/v3/...`` -> 3), None if not readable."""
    parts = key_expr.split("/")
    if len(parts) < 3 or parts[0] != "octscan" or not parts[1].startswith("v"):
        return None
    try:
        return int(parts[1][1:])
    except ValueError:
        return None


STREAM_BY_SUFFIX = {s.suffix: s for s in STREAMS}
CMD_JOINTS = "cmd/joints"
CMD_ESTOP = "cmd/estop"
CMD_STOP = "cmd/stop"
CMD_HOLD = "cmd/hold"
CMD_ACK = "cmd/ack"
STATE_JOINTS = "state/joints"
CAMERA_FRAME = "camera/frame"
OCT_BSCAN = "oct/bscan"
HEARTBEAT_BACKEND = "heartbeat/backend"
HEARTBEAT_BRIDGE = "heartbeat/bridge"
STATUS = "status"
FAULT = "fault"
SIM_TRUTH = "sim/truth"
SIM_STEP = "sim/step"
