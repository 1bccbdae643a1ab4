"""The backend's side of a robot bridge: commands out, states and images in (shared/PROTOCOL.md).

:class:`BridgeClient` declares the backend's liveliness token and heartbeat, publishes joint
commands and E-stops, and keeps a :class:`~octscan.bridge.transport.StreamCache` per incoming
stream. It watches the bridge's liveliness token to see a bridge come and go, and in lock-step
mode drives the twin's simulated time with :meth:`BridgeClient.sim_step`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge.messages import (
    BridgeStatus,
    BScan,
    EndoscopeFrame,
    EStop,
    Fault,
    FaultAck,
    GroundTruth,
    Heartbeat,
    Hold,
    JointCommand,
    JointState,
    SimStepReply,
    SimStepRequest,
)
from octscan.bridge.transport import (
    SessionSettings,
    StreamCache,
    StreamStats,
    TypedPublisher,
    decode_reply,
    now_ns,
    open_session,
)
from octscan.errors import OctscanError
from octscan.types import FloatArray


class BridgeError(OctscanError):
    """The bridge did not answer, refused a request or sent something unusable."""


@dataclass(frozen=True)
class BridgePresence:
    alive: bool
    """The bridge's liveliness token is present."""
    changes: int
    """How many times it appeared or vanished since the client started."""
    since_s: float
    """Seconds since the last change."""


class BridgeClient:
    """Typed access to one robot bridge over zenoh."""

    def __init__(
        self,
        settings: SessionSettings,
        robot: str = "twin",
        heartbeat_period_s: float = 0.02,
        subscribe_images: bool = True,
        session: zenoh.Session | None = None,
        on_joint_state: Callable[[JointState], None] | None = None,
        tap: Callable[[str, Any, bytes], None] | None = None,
        observer: bool = False,
        urgent: bool = False,
    ) -> None:
        """Open the session and subscribe.

        ``urgent``: the B-scans' and the joint states' delivery threads at the real-time priority
        (a control loop's clock and its measurement; ``StreamCache``'s ``urgent``).

        ``tap(suffix, message, payload)`` sees every message received, with its bytes as they
        came (a recorder), on zenoh's threads. ``observer``: a client that only watches (the
        web process): no liveliness token, no heartbeat; it may still send an E-stop.
        """
        self.robot = keys.validate_robot_id(robot)
        self.observer = observer
        self._own_session = session is None
        self.session = open_session(settings) if session is None else session
        s = self.session
        self._cmd = TypedPublisher[JointCommand](s, robot, keys.CMD_JOINTS)
        self._estop = TypedPublisher[EStop](s, robot, keys.CMD_ESTOP)
        self._stop_pub = TypedPublisher[EStop](s, robot, keys.CMD_STOP)
        self._heartbeat = TypedPublisher[Heartbeat](s, robot, keys.HEARTBEAT_BACKEND)
        self._hold = TypedPublisher[Hold](s, robot, keys.CMD_HOLD)
        self._ack = TypedPublisher[FaultAck](s, robot, keys.CMD_ACK)

        def raw(suffix: str) -> Callable[[Any, bytes], None] | None:
            if tap is None:
                return None
            return lambda message, payload: tap(suffix, message, payload)

        # Measurements are ordered: an old or replayed sample never becomes the latest.
        self.joints = StreamCache(s, robot, keys.STATE_JOINTS, JointState, on_joint_state,
                                  on_raw=raw(keys.STATE_JOINTS), ordered=True,
                                  urgent=urgent)  # fmt: skip
        self.status = StreamCache(s, robot, keys.STATUS, BridgeStatus, on_raw=raw(keys.STATUS))
        self.truth = StreamCache(s, robot, keys.SIM_TRUTH, GroundTruth,
                                 on_raw=raw(keys.SIM_TRUTH))  # fmt: skip
        self.bridge_heartbeat = StreamCache(s, robot, keys.HEARTBEAT_BRIDGE, Heartbeat)
        self.faults: list[Fault] = []
        self.fault_stream = StreamCache(s, robot, keys.FAULT, Fault, self.faults.append,
                                        on_raw=raw(keys.FAULT))  # fmt: skip
        self.frames: StreamCache[EndoscopeFrame] | None = None
        self.bscans: StreamCache[BScan] | None = None
        if subscribe_images:
            self.frames = StreamCache(s, robot, keys.CAMERA_FRAME, EndoscopeFrame,
                                      on_raw=raw(keys.CAMERA_FRAME), ordered=True)  # fmt: skip
            self.bscans = StreamCache(s, robot, keys.OCT_BSCAN, BScan, on_raw=raw(keys.OCT_BSCAN),
                                      ordered=True, urgent=urgent)  # fmt: skip
        self._step_seq = 0
        self._presence_lock = threading.Lock()
        self._alive = False
        self._changes = 0
        self._changed_at = time.monotonic()
        self._presence_event = threading.Event()
        self._liveliness_sub = s.liveliness().declare_subscriber(
            keys.key(robot, keys.LIVELINESS_BRIDGE), self._on_liveliness, history=True
        )
        # The backend's presence: its token and its heartbeat (an observer has neither: the
        # bridge must not count it as the backend that commands it).
        self._token: Any = None
        if not observer:
            self._token = s.liveliness().declare_token(keys.key(robot, keys.LIVELINESS_BACKEND))
        self._heartbeat_period_s = heartbeat_period_s
        self._stop = threading.Event()
        self._heartbeat_thread = threading.Thread(
            target=self._heartbeat_loop, name="octscan-backend-heartbeat", daemon=True
        )
        if not observer:
            self._heartbeat_thread.start()

    # -- presence ---------------------------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        if alive:
            # A (re)started bridge numbers its messages from 0 again.
            for cache in (self.joints, self.frames, self.bscans):
                if cache is not None:
                    cache.source_restarted()
        with self._presence_lock:
            if alive != self._alive:
                self._alive = alive
                self._changes += 1
                self._changed_at = time.monotonic()
        self._presence_event.set()

    def presence(self) -> BridgePresence:
        with self._presence_lock:
            return BridgePresence(self._alive, self._changes, time.monotonic() - self._changed_at)

    def wait_for_bridge(self, timeout_s: float) -> None:
        """Block until the bridge's liveliness token and its first joint state are seen."""
        deadline = time.monotonic() + timeout_s
        while not self.presence().alive:
            self._presence_event.clear()
            if time.monotonic() >= deadline:
                raise BridgeError(f"no bridge '{self.robot}' appeared within {timeout_s:g} s")
            self._presence_event.wait(min(0.05, max(0.0, deadline - time.monotonic())))
        if self.joints.latest() is None:
            left = max(0.0, deadline - time.monotonic())
            if self.joints.wait_for_next(left) is None and self.joints.latest() is None:
                raise BridgeError(f"bridge '{self.robot}' is up but sends no joint state")

    # -- commands ---------------------------------------------------------------------------
    def send_joint_command(
        self, position: FloatArray, velocity_limit: FloatArray | None = None
    ) -> int:
        """Publish a position target x (5,); returns its seq."""
        self._commanding("a joint command")
        msg = JointCommand(
            position=np.asarray(position, dtype=float),
            velocity_limit=np.zeros(5) if velocity_limit is None else np.asarray(velocity_limit),
        )
        return self._cmd.publish(msg)

    def _commanding(self, what: str) -> None:
        if self.observer:
            raise BridgeError(f"an observer client sends no {what} (only the controller does)")

    def estop(self, engage: bool = True, reason: str = "") -> int:
        """Engage (or reset) the E-stop on ``cmd/estop``: the controller's key."""
        return self._estop.publish(EStop(engage=engage, reason=reason))

    def stop(self, reason: str = "") -> int:
        """Engage the E-stop on ``cmd/stop`` (minor 2): a watcher's key, which cannot reset.

        Under the bus's access control (:mod:`octscan.bridge.acl`) the web process may send
        this and nothing else; a bridge older than minor 2 ignores it (the controller, told
        as well, engages on ``cmd/estop``).
        """
        return self._stop_pub.publish(EStop(engage=True, reason=reason))

    def hold(self, reason: str = "") -> int:
        """Stop commanding on purpose (protocol minor 1): the bridge holds, latches nothing."""
        self._commanding("a hold")
        return self._hold.publish(Hold(reason=reason))

    def acknowledge_faults(self, code: str = "", operator: str = "") -> int:
        """Clear the bridge's latched faults (``code`` "": all of them; protocol minor 1)."""
        return self._ack.publish(FaultAck(code=code, operator=operator))

    def _heartbeat_loop(self) -> None:
        period = self._heartbeat_period_s
        next_t = time.monotonic()
        while not self._stop.is_set():
            self._heartbeat.publish(Heartbeat(sender="backend", period_s=period))
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    # -- lock-step --------------------------------------------------------------------------
    def sim_step(
        self, advance_s: float, after_command_seq: int = -1, timeout_s: float = 5.0
    ) -> SimStepReply:
        """Advance the twin's simulated time; returns once its outputs have arrived here."""
        request = SimStepRequest(
            advance_ns=round(advance_s * 1e9), after_command_seq=after_command_seq
        )
        request.header.seq = self._step_seq
        request.header.stamp_ns = now_ns()
        self._step_seq += 1
        replies = list(
            self.session.get(
                keys.key(self.robot, keys.SIM_STEP), payload=cdr.encode(request), timeout=timeout_s
            )
        )
        if not replies:
            raise BridgeError(
                f"no reply to sim/step within {timeout_s:g} s (is the twin in lock-step mode?)"
            )
        try:
            reply = decode_reply(replies[0], SimStepReply)
        except cdr.ProtocolError as exc:
            raise BridgeError(f"sim/step: {exc}") from exc
        if not reply.ok:
            raise BridgeError(f"sim/step refused: {reply.error}")
        waits: list[tuple[StreamCache[Any], int]] = [
            (self.joints, reply.joint_state_seq),
            (self.truth, reply.truth_seq),
        ]
        if self.frames is not None and reply.frames_published:
            waits.append((self.frames, reply.frame_seq))
        if self.bscans is not None and reply.bscans_published:
            waits.append((self.bscans, reply.bscan_seq))
        for cache, seq in waits:
            if cache.wait_for_seq(seq, timeout_s) is None:
                raise BridgeError(f"{cache.key}: seq {seq} announced by sim/step never arrived")
        return reply

    # -- health -----------------------------------------------------------------------------
    def stream_stats(self) -> dict[str, StreamStats]:
        caches: list[StreamCache[Any]] = [
            self.joints,
            self.status,
            self.truth,
            self.bridge_heartbeat,
            self.fault_stream,
        ]
        caches += [c for c in (self.frames, self.bscans) if c is not None]
        return {c.suffix: c.stats() for c in caches}

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._heartbeat_thread.is_alive():
            self._heartbeat_thread.join(timeout=1.0)
        try:
            if self._token is not None:
                self._token.undeclare()
        finally:
            if self._own_session:
                self.session.close()

    def __enter__(self) -> BridgeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
