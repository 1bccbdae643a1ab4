"""The 3D view's latest-state updater: the loop hands over a reference and never waits.

:class:`SceneUpdater` applies the newest published :class:`~octscan.viz.scene3d.SceneState` to a
scene (:class:`~octscan.viz.scene3d.Scene3D`, or any :class:`SceneSink`) on a thread of its own,
rate-limited, and not at all while nobody watches: the scene's update turns every B-scan into a
texture (a polar-to-Cartesian resampling and the contact overlay), about a seventh of the web
process's time with the console open when profiled (py-spy, docs/service.md), for a 3D view the
console hides by default on a machine without a GPU.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from octscan.viz.scene3d import SceneState

U8Array = npt.NDArray[np.uint8]
_log = logging.getLogger(__name__)

UNWATCHED_POLL_S = 0.25
"""While no viewer is connected, how often the updater looks for one (a viewer that connects
sees the newest state within this, plus one update)."""


class SceneSink(Protocol):
    """What a :class:`SceneUpdater` drives: :class:`~octscan.viz.scene3d.Scene3D`, or a fake.

    A sink may also have ``viewers() -> int`` (how many clients watch it): with none, updates
    wait for one. A sink without it is always updated.
    """

    def update(self, state: SceneState) -> None: ...


class SceneUpdater:
    """Applies the newest published :class:`SceneState` to a scene at most ``rate_hz`` times/s.

    :meth:`publish` only swaps a reference under a lock the updater's thread holds for a few
    instructions, never during an update: the control loop never waits on viser. States
    published while an update runs or the rate limit holds are replaced by newer ones (counted in
    :attr:`dropped`); the newest is always applied eventually. A dropped state's B-scan is not
    lost with it: a newer state without one (``bscan_polar`` None, "keep the last") is applied
    with the newest B-scan published since the last update, so the view never misses the scans
    that arrive at a different rate than the poses. An exception in an update is logged once,
    counted and kept in :attr:`last_error`: a viewer fault must not stop a scan.

    While the sink has no viewer (its ``viewers()`` is 0) nothing is applied: the newest state
    (with the newest B-scan) is kept, counted in :attr:`unwatched`, and applied as soon as a
    viewer connects.
    """

    def __init__(self, scene: SceneSink, rate_hz: float = 15.0) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: must be positive and finite, got {rate_hz!r}")
        self._scene = scene
        self._period_s = 1.0 / float(rate_hz)
        self._lock = threading.Lock()
        self._idle = threading.Condition(self._lock)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending: SceneState | None = None
        self._pending_bscan: U8Array | None = None
        self._held: SceneState | None = None
        """The newest state not applied for want of a viewer."""
        self._busy = False
        self._published = 0
        self._applied = 0
        self._dropped = 0
        self._unwatched = 0
        self._errors = 0
        self.last_error: BaseException | None = None
        self.last_applied: SceneState | None = None
        self._thread = threading.Thread(target=self._run, name="octscan-scene3d", daemon=True)
        self._thread.start()

    def publish(self, state: SceneState) -> None:
        """Hand over the newest snapshot; returns at once. Ignored after :meth:`close`."""
        with self._lock:
            self._published += 1
            if self._stop.is_set():
                self._dropped += 1
                return
            if self._pending is not None:
                self._dropped += 1
            self._pending = state
            if state.bscan_polar is not None:
                self._pending_bscan = state.bscan_polar
        self._wake.set()

    @property
    def published(self) -> int:
        """States handed to :meth:`publish`."""
        return self._published

    @property
    def applied(self) -> int:
        """States passed to the scene's update (including ones whose update raised)."""
        return self._applied

    @property
    def dropped(self) -> int:
        """States replaced by a newer one before they were applied, or published after close."""
        return self._dropped

    @property
    def unwatched(self) -> int:
        """States taken while no viewer watched (not applied; the newest is, once one does)."""
        return self._unwatched

    @property
    def errors(self) -> int:
        """Updates that raised."""
        return self._errors

    def wait_idle(self, timeout_s: float = 2.0) -> bool:
        """Block until no state is pending or being applied; False on timeout (for tests, demos)."""
        with self._idle:
            return self._idle.wait_for(
                lambda: self._pending is None and not self._busy, timeout=timeout_s
            )

    def _watched(self) -> bool:
        viewers = getattr(self._scene, "viewers", None)
        return viewers is None or int(viewers()) > 0

    def _run(self) -> None:
        next_s = 0.0
        while True:
            self._wake.wait(UNWATCHED_POLL_S if self._held is not None else None)
            if self._stop.is_set():
                break
            # Hold the rate limit first, then take the newest state: what arrived meanwhile wins.
            delay = next_s - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            watched = self._watched()
            with self._lock:
                state, self._pending = self._pending, None
                bscan, self._pending_bscan = self._pending_bscan, None
                self._wake.clear()
                held, self._held = self._held, None
                self._busy = state is not None or (held is not None and watched)
            if held is not None and held.bscan_polar is not None and bscan is None:
                bscan = held.bscan_polar  # the newest B-scan is the held state's
            if state is None:
                state = held  # nothing newer: the held state, if a viewer came
            if state is None:
                continue
            if state.bscan_polar is None and bscan is not None:
                state = dataclasses.replace(state, bscan_polar=bscan)
            if not watched:
                with self._idle:
                    self._held = state
                    self._unwatched += state is not held
                    self._busy = False
                    self._idle.notify_all()
                continue
            next_s = time.monotonic() + self._period_s
            try:
                self._scene.update(state)
            except Exception as exc:  # any: a viewer fault must not take the loop down
                if self._errors == 0:
                    _log.exception("3D scene update failed (further failures are only counted)")
                self._errors += 1
                self.last_error = exc
            with self._idle:
                self._applied += 1
                self.last_applied = state
                self._busy = False
                self._idle.notify_all()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread after the update in progress; pending states are dropped."""
        with self._lock:
            self._stop.set()
            if self._pending is not None:
                self._dropped += 1
                self._pending = None
                self._pending_bscan = None
            self._held = None
        self._wake.set()
        self._thread.join(timeout=timeout_s)
        with self._idle:
            self._idle.notify_all()

    def __enter__(self) -> SceneUpdater:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["SceneSink", "SceneUpdater", "UNWATCHED_POLL_S"]
