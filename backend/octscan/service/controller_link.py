"""How the web process reaches the controller: over zenoh (a process of its own), or in-process.

Both links give the same JSON: :class:`RemoteController` signs each request
(:mod:`octscan.controller.auth`) and sends it as a zenoh query, and keeps the controller's
published state, telemetry, overlay and events; :class:`LocalController` calls a
:class:`~octscan.controller.api.ControllerApi` in this process (tests that reach into the
runtime), its answers passed through JSON as the remote ones are.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from typing import Any, Protocol

import zenoh

from octscan.bridge import keys
from octscan.controller.api import ControllerApi
from octscan.controller.auth import sign
from octscan.controller.scans import RequestRefused
from octscan.controller.server import (
    EVENT,
    LIVELINESS_CONTROLLER,
    OVERLAY,
    STATE,
    TELEMETRY,
    request_key,
)
from octscan.controller.streams import Latest

EVENTS_KEPT = 200


class ControllerLink(Protocol):
    telemetry: Latest[dict[str, Any]]
    overlay: Latest[dict[str, Any]]

    def call(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]: ...

    async def call_async(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`call` for a coroutine on the event loop, which it does not block."""
        ...

    def state(self) -> dict[str, Any] | None: ...

    def events_since(self, n: int) -> list[dict[str, Any]]: ...

    def connected(self) -> bool: ...

    def close(self) -> None: ...


def _answer(op: str, payload: bytes) -> dict[str, Any]:
    try:
        answer = json.loads(payload)
    except ValueError as exc:
        raise RequestRefused(f"the controller's answer to {op} is not JSON: {exc}", 502) from exc
    if not answer.get("ok"):
        raise RequestRefused(str(answer.get("detail", "refused")), int(answer.get("status", 500)))
    return dict(answer)


class LocalController:
    """A controller runtime in this process, through its API."""

    def __init__(self, api: ControllerApi) -> None:
        self.api = api
        self.telemetry = api.runtime.telemetry
        self.overlay = api.runtime.overlay

    def call(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        result = self.api.handle(op, dict(args or {}))
        return dict(json.loads(json.dumps(result)))

    async def call_async(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        return await asyncio.to_thread(self.call, op, args)

    def state(self) -> dict[str, Any] | None:
        return dict(json.loads(json.dumps(self.api.state())))

    def events_since(self, n: int) -> list[dict[str, Any]]:
        return self.api.runtime.events_since(n)

    def connected(self) -> bool:
        return True

    def close(self) -> None:
        pass


class RemoteController:
    """An ``octscan controller`` process, over zenoh."""

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        key: bytes,
        timeout_s: float = 2.0,
        state_period_s: float = 0.1,
    ) -> None:
        self.session = session
        self.stale_after_s = max(3.0, 20 * state_period_s)
        """A state older than this is not shown (the controller stopped publishing, its
        liveliness token lingering); a controller that stops is seen by its token at once."""
        self.robot = robot
        self._key = key
        self.timeout_s = timeout_s
        self.telemetry: Latest[dict[str, Any]] = Latest()
        self.overlay: Latest[dict[str, Any]] = Latest()
        self._lock = threading.Lock()
        self._state: dict[str, Any] | None = None
        self._state_at = -1e9
        self._events: list[dict[str, Any]] = []
        self._alive = False
        self._alive_event = threading.Event()

        def sub(suffix: str, on: Any) -> Any:
            return session.declare_subscriber(
                keys.key(robot, suffix), lambda s: on(json.loads(s.payload.to_bytes()))
            )

        self._subs = [
            sub(STATE, self._on_state),
            sub(TELEMETRY, self.telemetry.publish),
            sub(OVERLAY, self.overlay.publish),
            sub(EVENT, self._on_event),
        ]
        self._liveliness = session.liveliness().declare_subscriber(
            keys.key(robot, LIVELINESS_CONTROLLER), self._on_liveliness, history=True
        )

    # -- from the controller (zenoh's threads) -----------------------------------------------
    def _on_state(self, state: dict[str, Any]) -> None:
        with self._lock:
            # A state published before a request's answer may arrive after it: keep the newest.
            if self._state is not None and state["time_s"] < self._state["time_s"]:
                return
            self._state, self._state_at = state, time.monotonic()

    def _on_event(self, entry: dict[str, Any]) -> None:
        with self._lock:
            if self._events and entry["n"] <= self._events[-1]["n"]:
                return  # had it (from the catch-up)
            self._events.append(entry)
            del self._events[:-EVENTS_KEPT]

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        self._alive = sample.kind == zenoh.SampleKind.PUT
        if self._alive:
            with self._lock:
                # A (re)started controller numbers its events from 1 again: its log replaces
                # the one kept here (the catch-up below asks for it).
                self._events = []
            self._alive_event.set()
            threading.Thread(target=self._catch_up, daemon=True).start()
        else:
            self._alive_event.clear()

    def _catch_up(self) -> None:
        """A controller (re)appeared: the events it logged before we listened."""
        try:
            events = self.call("events", {"since": 0})["events"]
        except RequestRefused:
            return
        with self._lock:
            known = {e["n"] for e in self._events}
            merged = [e for e in events if e["n"] not in known] + self._events
            self._events = sorted(merged, key=lambda e: int(e["n"]))[-EVENTS_KEPT:]

    # -- to the controller -------------------------------------------------------------------
    def wait_connected(self, timeout_s: float) -> bool:
        return self._alive_event.wait(timeout_s)

    def connected(self) -> bool:
        return self._alive

    def call(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        """One signed request's result.

        RequestRefused with the controller's status when refused, 503 when it does not answer.
        """
        body, signature = sign(self._key, op, dict(args or {}))
        replies = self.session.get(
            request_key(self.robot, op), payload=body, attachment=signature,
            timeout=self.timeout_s,
        )  # fmt: skip
        for reply in replies:
            if reply.ok is not None:
                return self._result(op, reply.ok.payload.to_bytes())
        raise self._no_answer(op)

    async def call_async(self, op: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`call` without a thread: the reply (on zenoh's thread) resolves a future.

        For the E-stop: a blocking call costs the request two more thread hand-offs (to the
        thread pool and back), each a wait for the CPU when a browser shares it. The reply
        callback runs on zenoh's own thread (``indirect=False``): by default zenoh-python starts
        a Python thread for each callback handler, and with a browser beside it that start alone
        took up to 0.12 s of the E-stop's answer (measured, docs/service.md "Priorities").
        """
        loop = asyncio.get_running_loop()
        done: asyncio.Future[bytes | None] = loop.create_future()

        def settle(payload: bytes | None) -> None:
            if not done.done():
                done.set_result(payload)

        def to_loop(payload: bytes | None) -> None:
            try:
                loop.call_soon_threadsafe(settle, payload)
            except RuntimeError:
                pass  # the event loop closed meanwhile (the service stopping): nobody waits

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                to_loop(reply.ok.payload.to_bytes())

        def on_end() -> None:  # every reply in, or the timeout: a no-op after the answer
            to_loop(None)

        body, signature = sign(self._key, op, dict(args or {}))
        self.session.get(
            request_key(self.robot, op), payload=body, attachment=signature,
            timeout=self.timeout_s,
            handler=zenoh.handlers.Callback(on_reply, on_end, indirect=False),
        )  # fmt: skip
        payload = await done
        if payload is None:
            raise self._no_answer(op)
        return self._result(op, payload)

    def _result(self, op: str, payload: bytes) -> dict[str, Any]:
        answer = _answer(op, payload)
        if answer.get("state") is not None:
            self._on_state(answer["state"])
        return dict(answer.get("result") or {})

    def _no_answer(self, op: str) -> RequestRefused:
        return RequestRefused(
            f"the controller did not answer {op} within {self.timeout_s:g} s "
            "(is `octscan controller` running and reachable?)", 503,
        )  # fmt: skip

    def state(self) -> dict[str, Any] | None:
        """The controller's newest state; None while it is gone or silent."""
        with self._lock:
            fresh = time.monotonic() - self._state_at <= self.stale_after_s
            return self._state if self._alive and fresh else None

    def refresh_state(self) -> dict[str, Any] | None:
        """The controller's state asked for now (its answer replaces the published one)."""
        try:
            self._on_state(self.call("state"))
        except RequestRefused:
            pass
        return self.state()

    def events_since(self, n: int) -> list[dict[str, Any]]:
        with self._lock:
            return [e for e in self._events if e["n"] > n]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._liveliness.undeclare()
