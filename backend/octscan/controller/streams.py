"""The newest value of each live stream, for any number of slow or fast readers.

The control loop publishes and never waits: a :class:`Latest` holds one value and a version
number; a WebSocket handler awaits a version newer than the one it sent last, so a slow client
skips what it had no time for (it drops, the loop does not slow down). Readers poll at
``POLL_S``: cheap, and it keeps the loop thread free of any asyncio machinery.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Generic, TypeVar

T = TypeVar("T")

POLL_S = 0.004
"""How often a waiting reader looks for a newer value (well below a 20 ms control period)."""


class Latest(Generic[T]):
    """One stream's newest value; thread-safe publish, async wait."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._value: T | None = None
        self._version = 0

    def publish(self, value: T) -> int:
        with self._lock:
            self._value = value
            self._version += 1
            self._changed.notify_all()
            return self._version

    def wait_newer(self, than: int, timeout_s: float) -> tuple[int, T | None]:
        """For a thread: the newest value once its version exceeds ``than`` (or on timeout)."""
        with self._lock:
            self._changed.wait_for(lambda: self._version > than, timeout_s)
            return self._version, self._value

    def get(self) -> tuple[int, T | None]:
        with self._lock:
            return self._version, self._value

    async def newer(self, than: int, timeout_s: float | None = None) -> tuple[int, T | None]:
        """The newest value once its version exceeds ``than`` (or the current one on timeout)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            version, value = self.get()
            if version > than or (deadline is not None and time.monotonic() >= deadline):
                return version, value
            await asyncio.sleep(POLL_S)
