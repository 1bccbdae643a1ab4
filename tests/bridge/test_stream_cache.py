"""A stream's wait for its next message ends early when told to (the E-stop wakes the loop)."""

from __future__ import annotations

import threading
import time

from octscan.bridge import keys
from octscan.bridge import messages as msg
from octscan.bridge.transport import SessionSettings, StreamCache, open_session
from octscan.processes import free_loopback_port


def _cache() -> tuple[object, StreamCache[msg.BScan]]:
    session = open_session(SessionSettings(listen=(f"tcp/127.0.0.1:{free_loopback_port()}",)))
    return session, StreamCache(session, "twin", keys.OCT_BSCAN, msg.BScan)


def _later(seconds: float, *actions: object) -> threading.Thread:
    def run() -> None:
        time.sleep(seconds)
        for action in actions:
            action()  # type: ignore[operator]

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_a_wait_ends_at_a_wake_once_its_condition_holds_not_at_its_timeout():
    session, cache = _cache()
    try:
        engaged = threading.Event()
        _later(0.05, engaged.set, cache.wake)
        t0 = time.monotonic()
        assert cache.wait_for_seq(0, 30.0, engaged.is_set) is None  # no B-scan ever came
        waited_s = time.monotonic() - t0
        assert waited_s < 10.0, f"the wake did not end the wait ({waited_s:.1f} s)"
        # Its condition already true: the wait does not even begin.
        t0 = time.monotonic()
        assert cache.wait_for_seq(0, 30.0, engaged.is_set) is None
        assert time.monotonic() - t0 < 10.0
    finally:
        session.close()  # type: ignore[attr-defined]


def test_a_wake_without_the_condition_leaves_the_wait_to_its_timeout():
    session, cache = _cache()
    try:
        _later(0.02, cache.wake)
        t0 = time.monotonic()
        assert cache.wait_for_seq(0, 0.3, lambda: False) is None
        assert cache.wait_for_seq(0, 0.05) is None  # and with no condition at all
        assert time.monotonic() - t0 >= 0.3
    finally:
        session.close()  # type: ignore[attr-defined]
