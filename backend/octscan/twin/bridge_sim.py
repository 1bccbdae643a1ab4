"""``octscan bridge-sim``: the digital twin as a robot bridge, speaking only the protocol.

It listens on zenoh (shared/PROTOCOL.md), takes joint commands and E-stops, and publishes joint
states, endoscope frames, B-scans, heartbeats, status, faults and ground truth.

- **realtime**: on the wall clock. A joint thread runs the low-level loop (``twin.joint_rate_hz``)
  and publishes states; a camera thread renders at ``twin.camera_rate_hz`` and an OCT thread
  acquires at ``twin.oct_rate_hz``, each on absolute deadlines so that intervals do not drift.
  The render threads snapshot the true state under the lock and render outside it.
- **lockstep**: simulated time advances only on a ``sim/step`` query: the twin runs its joint loop
  over the requested time, renders and acquires whatever falls due, publishes it, then replies
  with the sequence numbers it published. Deterministic, and as fast as the machine allows.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.bridge.transport import TypedPublisher, open_session, session_settings
from octscan.config import Config
from octscan.realtime import RealtimeThreads, raise_thread_priority
from octscan.twin.camera_process import CameraProcess
from octscan.twin.simulator import NS, TruthSnapshot, TwinSimulator, lockstep_ticks
from octscan.workers import WorkerError

RATE_WINDOW_S = 1.0


class _Rate:
    """Events per second over the last second."""

    def __init__(self) -> None:
        self._times: deque[float] = deque()

    def tick(self, t: float) -> None:
        self._times.append(t)
        while self._times and self._times[0] < t - RATE_WINDOW_S:
            self._times.popleft()

    def hz(self, t: float) -> float:
        while self._times and self._times[0] < t - RATE_WINDOW_S:
            self._times.popleft()
        return len(self._times) / RATE_WINDOW_S


class BridgeSim:
    """The twin behind zenoh."""

    def __init__(
        self,
        config: Config,
        session: zenoh.Session | None = None,
        log: Callable[[str], None] | None = None,
        realtime_threads: bool = False,
    ) -> None:
        """The twin's bridge on ``session`` (default: its own, listening on the endpoint).

        ``realtime_threads``: every thread of this process at a real-time priority in real
        time (``octscan bridge-sim``; not a twin inside another process, a test's).
        """
        self.config = config
        self.time_mode = config.twin.time_mode
        self.robot = config.bridge.robot_id
        self.sim = TwinSimulator(config, name=f"octscan twin ({self.robot})")
        self.lock = threading.RLock()
        """The simulation's state: held for a tick or a snapshot, never across a send."""
        self._state_lock = threading.Lock()
        """Orders joint-state (and truth) sends: a later seq never carries an older state."""
        self._command_arrived = threading.Condition(self.lock)
        self._log = log or (lambda _line: None)
        self._own_session = session is None
        self.session = (
            open_session(session_settings(config, "bridge")) if session is None else session
        )
        s, r = self.session, self.robot
        self.pub_state = TypedPublisher[msg.JointState](s, r, keys.STATE_JOINTS)
        self.pub_frame = TypedPublisher[msg.EndoscopeFrame](s, r, keys.CAMERA_FRAME)
        self.pub_bscan = TypedPublisher[msg.BScan](s, r, keys.OCT_BSCAN)
        self.pub_heartbeat = TypedPublisher[msg.Heartbeat](s, r, keys.HEARTBEAT_BRIDGE)
        self.pub_status = TypedPublisher[msg.BridgeStatus](s, r, keys.STATUS)
        self.pub_fault = TypedPublisher[msg.Fault](s, r, keys.FAULT)
        self.pub_truth = TypedPublisher[msg.GroundTruth](s, r, keys.SIM_TRUTH)
        self._rates = {"joint": _Rate(), "camera": _Rate(), "oct": _Rate()}
        self._last_backend_heartbeat = -1.0
        self._last_seen_command_seq = -1
        self._backend_token = False
        self._stop = threading.Event()
        self._changed = threading.Event()
        """The joint loop saw the state change: the events thread sends the faults and status
        (a fault is sent reliably and may block on a congested link: never in the joint loop)."""
        self._threads: list[threading.Thread] = []
        self.realtime_threads = (
            RealtimeThreads() if realtime_threads and self.time_mode == "realtime" else None
        )
        """Every thread of this process at a real-time priority, as they appear
        (``octscan bridge-sim``, a process of its own: :class:`octscan.realtime.RealtimeThreads`);
        the sensors' messages leave when they are taken, whatever else the host does."""
        self._camera = CameraProcess(config) if self.time_mode == "realtime" else None
        """The camera's renders, in real time: in a process of their own
        (:mod:`octscan.twin.camera_process`), off the interpreter that times the OCT."""
        """zenoh's I/O threads at the real-time priority as they appear: the sensors' messages
        leave when they are sent, not when a busy machine next runs zenoh's writer."""
        self._subs = [
            s.declare_subscriber(keys.any_version_key(r, keys.CMD_JOINTS), self._on_command),
            s.declare_subscriber(keys.any_version_key(r, keys.CMD_ESTOP), self._on_estop),
            s.declare_subscriber(keys.any_version_key(r, keys.CMD_STOP), self._on_stop),
            s.declare_subscriber(keys.any_version_key(r, keys.CMD_HOLD), self._on_hold),
            s.declare_subscriber(keys.any_version_key(r, keys.CMD_ACK), self._on_ack),
            s.declare_subscriber(
                keys.any_version_key(r, keys.HEARTBEAT_BACKEND), self._on_backend_heartbeat
            ),
            s.liveliness().declare_subscriber(
                keys.key(r, keys.LIVELINESS_BACKEND), self._on_backend_liveliness, history=True
            ),
        ]
        self._queryable = None
        if self.time_mode == "lockstep":
            self._queryable = s.declare_queryable(keys.key(r, keys.SIM_STEP), self._on_step)
        self._token = s.liveliness().declare_token(keys.key(r, keys.LIVELINESS_BRIDGE))

    # -- inputs (zenoh threads) ---------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        with self.lock:
            c = self.sim.counters
            before = (c.commands_accepted, c.rejected_estop)
            cmd = self.sim.receive_command(
                keys.version_of_key(str(sample.key_expr)), sample.payload.to_bytes()
            )
            # A lock-step sim/step waits for the command it is about: only a command the twin
            # took (or refused for the E-stop) counts, so that a rejected one with a high seq
            # (garbage, another version, NaN) cannot release a step before the real one is in.
            if cmd is not None and (c.commands_accepted, c.rejected_estop) != before:
                self._last_seen_command_seq = max(self._last_seen_command_seq, cmd.header.seq)
                self._command_arrived.notify_all()
        self._flush_faults()

    def _on_estop(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.sim.receive_estop(
                keys.version_of_key(str(sample.key_expr)), sample.payload.to_bytes()
            )
        self._flush_faults()
        self._publish_status()

    def _on_stop(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.sim.receive_stop(
                keys.version_of_key(str(sample.key_expr)), sample.payload.to_bytes()
            )
        self._flush_faults()
        self._publish_status()

    def _on_hold(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.sim.receive_hold(
                keys.version_of_key(str(sample.key_expr)), sample.payload.to_bytes()
            )
        self._flush_faults()
        self._publish_status()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        with self.lock:
            cleared = self.sim.receive_ack(
                keys.version_of_key(str(sample.key_expr)), sample.payload.to_bytes()
            )
        if cleared:
            self._log(f"latched faults acknowledged: {', '.join(cleared)}")
        self._flush_faults()
        self._publish_status()

    def _on_backend_heartbeat(self, sample: zenoh.Sample) -> None:
        if keys.version_of_key(str(sample.key_expr)) != msg.PROTOCOL_VERSION:
            with self.lock:
                self.sim.reject_version(f"heartbeat on {sample.key_expr}")
            return
        try:
            beat = cdr.decode(msg.Heartbeat, sample.payload.to_bytes())
        except cdr.ProtocolError as exc:
            with self.lock:
                self.sim.reject_malformed(f"heartbeat: {exc}")
            return
        if beat.header.protocol_version != msg.PROTOCOL_VERSION:
            with self.lock:
                self.sim.reject_version(f"heartbeat v{beat.header.protocol_version}")
            return
        self._last_backend_heartbeat = time.monotonic()
        with self.lock:
            if self._backend_token and not self.sim.backend_alive:
                self.sim.set_backend_alive(True)

    def _on_backend_liveliness(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self._backend_token = alive
            if alive and not self.sim.backend_alive:
                self._last_seen_command_seq = -1  # a new backend counts from 0
            self.sim.set_backend_alive(alive)
        self._log(f"backend {'appeared' if alive else 'vanished'}")
        self._flush_faults()

    def _check_backend_heartbeat(self) -> None:
        """A backend whose heartbeat stopped is lost, even if its zenoh session lingers."""
        if not self.sim.backend_alive:
            return
        timeout = self.config.bridge.heartbeat_timeout_s
        if (
            self._last_backend_heartbeat >= 0
            and time.monotonic() - self._last_backend_heartbeat > timeout
        ):
            self.sim.set_backend_alive(False)

    # -- outputs ------------------------------------------------------------------------------
    def _flush_faults(self) -> None:
        with self.lock:
            pending, self.sim.faults = self.sim.faults, []
            stamp = self.sim.sim_time_ns
        for fault in pending:
            self.pub_fault.publish(fault, stamp)
            self._log(
                f"fault {fault.code} {'raised' if fault.active else 'cleared'}: {fault.message}"
            )

    def _publish_status(self) -> None:
        t = time.monotonic()
        rates = (self._rates["joint"].hz(t), self._rates["camera"].hz(t), self._rates["oct"].hz(t))
        with self.lock:
            status = self.sim.status(self.time_mode, rates)
            stamp = self.sim.sim_time_ns
        self.pub_status.publish(status, self._stamp(stamp))

    def _stamp(self, sim_ns: int) -> int:
        return sim_ns if self.time_mode == "lockstep" else time.time_ns()

    def _publish_state(self) -> tuple[int, int]:
        # Snapshot and send under one lock of their own, so that a later seq never carries an
        # older state; the simulation's lock only for the snapshot, so that the sensors' threads
        # never wait for a send (zenoh's, on a busy machine) to take theirs.
        with self._state_lock:
            with self.lock:
                state = self.sim.joint_state()
                truth = self.sim.truth_message()
                stamp = self._stamp(self.sim.sim_time_ns)
            return self.pub_state.publish(state, stamp), self.pub_truth.publish(truth, stamp)

    def _acquire_frame(self) -> int:
        sense = self.sim.endoscope_frame if self._camera is None else self._render_elsewhere
        try:
            seq = self._acquire(sense, self.pub_frame, "camera")
        except WorkerError as exc:
            # This frame is lost (the camera's rate says so); the worker starts again with the
            # next one.
            self._log(f"camera: a frame was not rendered: {exc}")
            return self.sim.frame_seq
        self.sim.frame_seq = seq
        return seq

    def _render_elsewhere(self, snapshot: TruthSnapshot) -> msg.EndoscopeFrame:
        assert self._camera is not None
        frame, visible = self._camera.frame(snapshot, self.sim.frame_seq)
        with self.lock:
            self.sim.last_visible = visible  # the next truth's markers' visible fractions
        return frame

    def _acquire_bscan(self) -> int:
        seq = self._acquire(self.sim.bscan, self.pub_bscan, "oct")
        self.sim.bscan_seq = seq
        return seq

    def _acquire(
        self, sense: Callable[[TruthSnapshot], Any], publisher: TypedPublisher[Any], rate: str
    ) -> int:
        """Take a sensor image of the true state now: snapshot under the lock, the rest outside.

        One thread per sensor (or the lock-step caller) renders and sends: the publisher's own
        lock keeps its sequence, and no other thread waits on the render or the send.
        """
        with self.lock:
            snapshot = self.sim.truth()
            stamp = self._stamp(self.sim.sim_time_ns)
        image = sense(snapshot)
        seq = publisher.publish(image, stamp)
        self._rates[rate].tick(time.monotonic())
        return seq

    # -- lock-step ----------------------------------------------------------------------------
    def _on_step(self, query: zenoh.Query) -> None:
        try:
            reply = self.step_from_payload(query.payload.to_bytes() if query.payload else b"")
        except Exception as exc:  # a twin bug must answer, not leave the client waiting
            self._log(f"sim/step failed: {exc!r}")
            reply = msg.SimStepReply(ok=False, error=f"twin error: {exc!r}")
        query.reply(query.key_expr, cdr.encode(reply))

    def step_from_payload(self, payload: bytes) -> msg.SimStepReply:
        try:
            request = cdr.decode(msg.SimStepRequest, payload)
        except cdr.ProtocolError as exc:
            with self.lock:
                self.sim.reject_malformed(f"sim/step: {exc}")
            return msg.SimStepReply(ok=False, error=f"malformed request: {exc}")
        if request.header.protocol_version != msg.PROTOCOL_VERSION:
            with self.lock:
                self.sim.reject_version(
                    f"sim/step protocol_version {request.header.protocol_version}"
                )
            return msg.SimStepReply(ok=False, error="unsupported protocol_version")
        if not 0 < request.advance_ns <= 10 * NS:
            return msg.SimStepReply(ok=False, error="advance_ns must be in (0, 10 s]")
        with self.lock:
            # The command and the step travel separately: wait for the one the step is about.
            deadline = time.monotonic() + 2.0
            while self._last_seen_command_seq < request.after_command_seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    return msg.SimStepReply(
                        ok=False, error=f"JointCommand {request.after_command_seq} never arrived"
                    )
                self._command_arrived.wait(left)
        return self.advance(request.advance_ns)

    def advance(self, advance_ns: int) -> msg.SimStepReply:
        """Run the twin over ``advance_ns`` of simulated time, publishing what falls due."""
        frames = bscans = 0
        with self.lock:
            start = self.sim.sim_time_ns
        for tick in lockstep_ticks(start, advance_ns, self.config.twin):
            with self.lock:
                self.sim.tick(tick.dt_ns / NS)
            self._rates["joint"].tick(time.monotonic())
            # In lock-step an image nobody subscribes to is not rendered: nothing could observe
            # it, and a headless scan on the model runs several times faster.
            if tick.frame and self.pub_frame.has_subscribers():
                self._acquire_frame()
                frames += 1
            if tick.bscan and self.pub_bscan.has_subscribers():
                self._acquire_bscan()
                bscans += 1
            if tick.state:
                self._publish_state()
        state_seq, truth_seq = self._publish_state()
        self._flush_faults()
        self._publish_status()
        with self.lock:
            return msg.SimStepReply(
                ok=True,
                sim_time_ns=self.sim.sim_time_ns,
                joint_state_seq=state_seq,
                frame_seq=max(self.sim.frame_seq, 0),
                bscan_seq=max(self.sim.bscan_seq, 0),
                truth_seq=truth_seq,
                frames_published=frames,
                bscans_published=bscans,
            )

    # -- real time ----------------------------------------------------------------------------
    def _periodic(
        self, name: str, period_s: float, body: Callable[[], object], urgent: bool = False
    ) -> threading.Thread:
        def run() -> None:
            if urgent:
                raise_thread_priority()
            next_t = time.monotonic()
            while not self._stop.is_set():
                body()
                next_t += period_s
                delay = next_t - time.monotonic()
                if delay < -period_s:
                    # Fell more than a period behind (machine stalled): skip, do not burst.
                    next_t = time.monotonic()
                    delay = 0.0
                if delay > 0:
                    self._stop.wait(delay)

        thread = threading.Thread(target=run, name=f"octscan-twin-{name}", daemon=True)
        thread.start()
        self._threads.append(thread)
        return thread

    def start(self) -> None:
        """Start the heartbeat (both modes) and, in real time, the joint, camera and OCT loops."""
        b, tw = self.config.bridge, self.config.twin
        self._periodic(
            "heartbeat",
            b.heartbeat_period_s,
            lambda: self.pub_heartbeat.publish(
                msg.Heartbeat(sender="bridge", period_s=b.heartbeat_period_s)
            ),
            urgent=True,
        )
        self._periodic("status", 0.1, self._status_tick)
        if self.time_mode == "lockstep":
            self._publish_state()
            return
        joint_dt = 1.0 / tw.joint_rate_hz
        every = max(1, round(tw.joint_rate_hz / tw.state_rate_hz))
        count = [0]

        last_state = [self._status_key()]

        def joint_tick() -> None:
            with self.lock:
                self._check_backend_heartbeat()
                self.sim.tick(joint_dt)
                state = self._status_key()
            self._rates["joint"].tick(time.monotonic())
            count[0] += 1
            if count[0] % every == 0:
                self._publish_state()
            if state != last_state[0]:  # status on every change, not only at 10 Hz
                last_state[0] = state
                self._changed.set()

        def send_changes() -> None:
            if self._changed.wait(0.05):
                self._changed.clear()
                self._flush_faults()
                self._publish_status()

        self._periodic("joints", joint_dt, joint_tick, urgent=True)  # the servo's own clock
        self._periodic("events", 0.0, send_changes)
        if self._camera is not None:
            self._camera.start()
        self._periodic("camera", 1.0 / tw.camera_rate_hz, self._acquire_frame)
        # The OCT is the controller's clock: its thread at a real-time priority where allowed
        # (octscan.realtime), as an OCT engine's acquisition runs on hardware of its own.
        self._periodic("oct", 1.0 / tw.oct_rate_hz, self._acquire_bscan, urgent=True)

    def _status_key(self) -> tuple[int, bool, frozenset[str]]:
        """What a status is sent at once for when it changes (shared/PROTOCOL.md, BridgeStatus)."""
        return self.sim.state_code(), self.sim.backend_alive, frozenset(self.sim.active_faults)

    def _status_tick(self) -> None:
        if self.realtime_threads is not None:
            self.realtime_threads.raise_new(time.monotonic())
        if self.time_mode == "lockstep":
            # Between steps nothing changes; repeating the state lets a late client see it.
            self._publish_state()
        self._flush_faults()
        self._publish_status()

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self._camera is not None:
            self._camera.close()
        try:
            self._token.undeclare()
        finally:
            if self._own_session:
                self.session.close()
