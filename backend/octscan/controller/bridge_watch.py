"""The service's safety watchdog on the bridge's heartbeat (shared/PROTOCOL.md, ``Heartbeat``).

The bridge sends a heartbeat every 20 ms; the service must see it stop within 100 ms. zenoh's
session lease and the WebSockets' pings are far slower, and a check on the control thread is
late whenever that thread is busy (a step, a report being written). So the heartbeats go to a
queue of their own (a zenoh ring channel, filled by zenoh's threads without Python's lock) and a
small thread of its own drains it every 5 ms.

A heartbeat's age is taken from its sender's stamp, not from when this thread happened to read
it: after a stall of this process (the GIL held by a long numpy call, a garbage collection, the
machine busy) the queued heartbeats still say the bridge was alive, so a stall alone never calls
a healthy bridge lost, and a bridge that stopped during the stall is seen as soon as the thread
runs. The sender's clock need not agree with ours: the age is measured against the smallest
(receive time - stamp) seen over the last ``OFFSET_WINDOW_S``, i.e. the clock offset plus the
fastest delivery, which follows a slow drift of either clock.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.realtime import raise_thread_priority

CHECK_PERIOD_S = 0.005
"""How often the watchdog thread drains the queue and decides."""

RING_CAPACITY = 16
"""Heartbeats kept between two checks (only the newest one matters)."""

OFFSET_WINDOW_S = 10.0
"""The clock offset is the minimum of (receive - stamp) over this long."""


class BridgeWatch:
    """Alive while the bridge's newest heartbeat is younger than ``lost_after_s``."""

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        lost_after_s: float,
        on_change: Callable[[bool, float], None] | None = None,
    ) -> None:
        """``on_change(alive, silence_s)`` runs on the watchdog thread at each change."""
        self.lost_after_s = lost_after_s
        self._on_change = on_change
        self._sub = session.declare_subscriber(
            keys.key(robot, keys.HEARTBEAT_BRIDGE), zenoh.handlers.RingChannel(RING_CAPACITY)
        )
        self._lock = threading.Lock()
        self._offsets: deque[tuple[float, float]] = deque()
        """(receive time, receive - stamp) [s], for the sliding minimum."""
        self._newest_stamp_s: float | None = None
        self._alive = False
        self.beats = 0
        self.rejected = 0
        self.losses = 0
        self.max_silence_s = 0.0
        """The longest silence seen while alive (how close the watchdog came to firing)."""
        self.lost_at_s: float | None = None
        """time.time() when the bridge was last declared lost."""
        self.lost_silence_s: float | None = None
        """The silence when it was: how long after its newest heartbeat the loss was seen."""
        self.priority = "normal"
        """What the watchdog thread's scheduling got (octscan.realtime)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="octscan-bridge-watch", daemon=True)
        self._thread.start()

    def _offset_s(self, now: float) -> float:
        # _offsets keeps only the entries that can still be the window's minimum (each smaller
        # than every later one): the minimum is the first, in O(1) per check; the newest is
        # always kept, so the deque is empty only when the window is.
        while len(self._offsets) > 1 and self._offsets[0][0] < now - OFFSET_WINDOW_S:
            self._offsets.popleft()
        return self._offsets[0][1]

    def _add_offset(self, now: float, offset_s: float) -> None:
        while self._offsets and self._offsets[-1][1] >= offset_s:
            self._offsets.pop()
        self._offsets.append((now, offset_s))

    def _drain(self, now: float) -> None:
        while (sample := self._sub.try_recv()) is not None:
            if keys.version_of_key(str(sample.key_expr)) != msg.PROTOCOL_VERSION:
                self.rejected += 1
                continue
            try:
                beat = cdr.decode(msg.Heartbeat, sample.payload.to_bytes())
            except cdr.ProtocolError:
                self.rejected += 1
                continue
            if beat.header.protocol_version != msg.PROTOCOL_VERSION:
                self.rejected += 1
                continue
            stamp_s = beat.header.stamp_ns * 1e-9
            self.beats += 1
            self._add_offset(now, now - stamp_s)
            if self._newest_stamp_s is None or stamp_s > self._newest_stamp_s:
                self._newest_stamp_s = stamp_s

    def silence_s(self, now: float | None = None) -> float | None:
        """Seconds since the newest heartbeat was sent, on our clock (None before the first)."""
        now = time.time() if now is None else now
        with self._lock:
            if self._newest_stamp_s is None or not self._offsets:
                return None
            return max(0.0, now - (self._newest_stamp_s + self._offset_s(now)))

    def check(self) -> bool:
        """Drain the queue and decide; returns whether the bridge is alive."""
        now = time.time()
        with self._lock:
            self._drain(now)
        silence = self.silence_s(now)
        alive = silence is not None and silence <= self.lost_after_s
        changed = alive != self._alive
        if alive and silence is not None:
            self.max_silence_s = max(self.max_silence_s, silence)
        self._alive = alive
        if changed:
            if not alive and silence is not None:
                self.losses += 1
                self.lost_at_s = now
                self.lost_silence_s = silence
            if self._on_change is not None:
                self._on_change(alive, silence if silence is not None else float("inf"))
        return alive

    def alive(self) -> bool:
        return self._alive

    def _run(self) -> None:
        self.priority = raise_thread_priority()
        while not self._stop.wait(CHECK_PERIOD_S):
            try:
                self.check()
            except Exception:  # the watchdog must outlive a bad sample; the next check decides
                time.sleep(CHECK_PERIOD_S)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self._sub.undeclare()
        except Exception:  # the session may be closed already
            pass
