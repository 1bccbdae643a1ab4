"""The controller on zenoh: its state, telemetry, overlay and events out; signed requests in.

Keys, under ``octscan/v1/<robot>/controller/`` (octscan's own, not the bridge protocol's):

- ``state``: bridge, active scan, path, E-stop, latches, streams, loop rate (JSON), every
  ``controller.state_period_s`` and at once on any event;
- ``telemetry``: one JSON object per control step (what ``/ws/telemetry`` sends), newest only
  (a slow link drops);
- ``overlay``: what the endoscope view draws (path, probe) per step, newest only;
- ``event``: each event as it is logged (JSON), reliable, in order;
- ``q/<op>``: a request (:class:`~octscan.controller.api.ControllerApi`) as a zenoh query whose
  payload is signed (:mod:`octscan.controller.auth`), answered ``{"ok": true, "result": ...}``
  or ``{"ok": false, "status": 409, "detail": "..."}``;

and the liveliness token ``alive/controller``. Publishing runs on threads of its own, off the
loop; requests run on a small pool, off zenoh's callback threads (an E-stop's answer waits for
the scan's end and must not hold zenoh's delivery of the bridge's messages).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from octscan.bridge import keys
from octscan.controller.api import ControllerApi
from octscan.controller.auth import RequestNotAuthentic, Verifier
from octscan.controller.scans import RequestRefused
from octscan.controller.streams import Latest
from octscan.errors import ConfigError

STATE = "controller/state"
TELEMETRY = "controller/telemetry"
OVERLAY = "controller/overlay"
EVENT = "controller/event"
REQUEST = "controller/q"
LIVELINESS_CONTROLLER = "alive/controller"

CHANGES_STATE = frozenset({"set_path", "start", "pause", "resume", "abort", "estop",
                           "estop_reset", "ack", "lease_lost", "home"})  # fmt: skip
"""Requests whose answer carries the controller's state after them."""


def request_key(robot: str, op: str) -> str:
    return keys.key(robot, f"{REQUEST}/{op}")


def _dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


class ControllerServer:
    """Serves one :class:`ControllerApi` on a zenoh session."""

    def __init__(self, session: zenoh.Session, api: ControllerApi, verifier: Verifier) -> None:
        self.session = session
        self.api = api
        self.verifier = verifier
        runtime = api.runtime
        robot = runtime.config.bridge.robot_id
        self.state_period_s = runtime.config.controller.state_period_s
        drop = zenoh.CongestionControl.DROP
        block = zenoh.CongestionControl.BLOCK

        def publisher(suffix: str, congestion: zenoh.CongestionControl) -> Any:
            return session.declare_publisher(
                keys.key(robot, suffix), congestion_control=congestion,
                priority=zenoh.Priority.INTERACTIVE_HIGH, reliability=zenoh.Reliability.RELIABLE,
            )  # fmt: skip

        self._state = publisher(STATE, block)
        self._telemetry = publisher(TELEMETRY, drop)
        self._overlay = publisher(OVERLAY, drop)
        self._event = publisher(EVENT, block)
        self._events: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        runtime.event_listeners.append(self._events.put)
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=3, thread_name_prefix="octscan-ctl-request")
        self._queryable = session.declare_queryable(keys.key(robot, f"{REQUEST}/*"), self._on_query)
        self._token = session.liveliness().declare_token(keys.key(robot, LIVELINESS_CONTROLLER))
        self._threads = [
            threading.Thread(target=self._stream, args=(runtime.telemetry, self._telemetry),
                             name="octscan-ctl-telemetry", daemon=True),
            threading.Thread(target=self._stream, args=(runtime.overlay, self._overlay),
                             name="octscan-ctl-overlay", daemon=True),
            threading.Thread(target=self._states, name="octscan-ctl-state", daemon=True),
        ]  # fmt: skip
        for thread in self._threads:
            thread.start()

    # -- requests ------------------------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        self._pool.submit(self._answer, query)

    def _answer(self, query: zenoh.Query) -> None:
        answer: dict[str, Any]
        try:
            payload = b"" if query.payload is None else query.payload.to_bytes()
            signature = None if query.attachment is None else query.attachment.to_bytes()
            op, args = self.verifier.verify(payload, signature)
            if str(query.key_expr).rsplit("/", 1)[-1] != op:
                raise RequestNotAuthentic(f"request {op!r} sent on {query.key_expr}")
            answer = {"ok": True, "result": self.api.handle(op, args)}
            if op in CHANGES_STATE:
                # The state after the request, with its answer: the web process shows it at
                # once, not at the next period.
                answer["state"] = self.api.state()
        except RequestNotAuthentic as exc:
            answer = {"ok": False, "status": 403, "detail": f"refused by the controller: {exc}"}
        except RequestRefused as exc:
            answer = {"ok": False, "status": exc.status_code, "detail": str(exc)}
        except ConfigError as exc:
            answer = {"ok": False, "status": 422, "detail": str(exc)}
        except Exception as exc:  # the controller answers whatever happens
            answer = {"ok": False, "status": 500, "detail": f"controller error: {exc!r}"}
        try:
            query.reply(query.key_expr, _dumps(answer))
        finally:
            query.drop()
        if answer.get("state") is not None:
            self.api.runtime.state_changed.set()  # and to every other web process

    # -- publishing ----------------------------------------------------------------------------
    def _stream(self, latest: Latest[dict[str, Any]], pub: Any) -> None:
        version = 0
        while not self._stop.is_set():
            version, value = latest.wait_newer(version, 0.2)
            if value is not None and not self._stop.is_set():
                pub.put(_dumps(value))

    def _states(self) -> None:
        changed = self.api.runtime.state_changed
        threads = self.api.runtime.realtime_threads
        while not self._stop.is_set():
            changed.wait(self.state_period_s)
            changed.clear()
            if threads is not None:
                threads.raise_new(time.monotonic())
            while True:
                try:
                    self._event.put(_dumps(self._events.get_nowait()))
                except queue.Empty:
                    break
            try:
                self._state.put(_dumps(self.api.state()))
            except Exception:  # noqa: S112  # a state that cannot be read now is sent next time
                continue

    def close(self) -> None:
        self._stop.set()
        self.api.runtime.state_changed.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._queryable.undeclare()
        self._token.undeclare()
