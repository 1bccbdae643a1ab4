"""Scheduling priority for the few threads whose timing is a safety signal.

The bridge's heartbeat thread and the service's heartbeat watchdog sleep almost all the time and
run for microseconds every few milliseconds. On a busy machine (the twin, the service, a browser
and test runners on two cores) the scheduler may still keep such a thread waiting for tens of
milliseconds, and a heartbeat that is late by 80 ms reads as a lost bridge. Robot controllers run
these threads at a real-time priority (SCHED_FIFO); this does the same where the process is
allowed to (root or CAP_SYS_NICE), else asks for a better nice value, else leaves it.

Whole processes get a niceness (:func:`set_process_nice`): the controller above the rest
(``CONTROLLER_NICE``), the real-time twin next (``TWIN_NICE``), worker processes below them all
(``octscan.workers.WORKER_NICE``).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

FIFO_PRIORITY = 10
"""Low among real-time priorities (1-99): above every normal thread, below the kernel's own."""

CONTROLLER_NICE = -10
"""``octscan controller``'s niceness, where allowed: its loop runs a few ms per 20 ms period
and must get them when a browser, the web process and the twin's renderer want the cores."""

TWIN_NICE = -5
"""``octscan bridge-sim``'s niceness in real time, where allowed: the twin stands in for a robot
whose sensors and servos run on hardware of their own, at their rates whatever else the host
does. At an ordinary niceness a browser or a test runner beside it on two cores delayed its
B-scans (the controller's clock) and joint states, and the scans tracked worse. Below the
controller, which must win the cores for its few ms per period."""


def raise_thread_priority() -> str:
    """Raise the calling thread's priority as far as allowed; returns what it got, in words."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO"):
        try:
            # pid 0 is the calling thread on Linux.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            return f"SCHED_FIFO {FIFO_PRIORITY}"
        except (PermissionError, OSError):
            pass
    if hasattr(os, "setpriority") and hasattr(threading, "get_native_id"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
            return "nice -10"
        except (PermissionError, OSError):
            pass
    return "normal"


BASE_FIFO_PRIORITY = 2
"""The real-time priority of every other thread of the controller and the real-time twin
(:class:`RealtimeThreads`): above every normal thread and the web process, below the clocks and
watchdogs at ``FIFO_PRIORITY``."""

WEB_FIFO_PRIORITY = 1
"""The web process's light threads (``octscan serve``, ``octscan demo``): its event loop, zenoh's
threads, its watchdogs. Above the browser and every normal process, so that an E-stop and the
operator's requests are answered whatever the host does; below the controller and the twin."""

WEB_ORDINARY_THREADS = ("octscan-scene3d",)
"""The web process's threads that stay at an ordinary priority: the 3D view's updater (15 scene
updates a second while a viewer watches, each B-scan resampled into a texture). The thread pool
of the synchronous handlers is raised with the rest: at an ordinary priority, a handler holding
the interpreter's lock while the browser preempted it kept the E-stop's reply waiting up to
0.2 s (docs/service.md, "Priorities")."""


class RealtimeThreads:
    """Puts every thread of this process at a real-time priority, as the threads appear.

    For the processes that are the robot's real-time side: ``octscan controller`` and the
    real-time twin (``octscan bridge-sim``). Their threads are light (a few tenths of a core in
    all, measured: docs/service.md, "Priorities"); their heavy work runs in worker processes at
    an ordinary priority (reports and path checks, the twin's camera renders). A thread already
    at a real-time priority (a clock or a watchdog at ``FIFO_PRIORITY``) keeps it; the others get
    ``BASE_FIFO_PRIORITY``.

    Why the whole process and not only its clocks: every Python thread holds the interpreter's
    lock in turn, and one preempted while holding it (by a browser's renderer, at an ordinary
    priority) stopped the clock threads as surely as if they were ordinary themselves. Measured
    with the console open beside circle scans (bench_console_load): the controller's step
    interval p99 65-82 ms in four runs with only the clocks and zenoh's I/O threads raised,
    22 ms with every thread of the controller and the twin raised.

    zenoh and Python start threads at any time (a link's threads when it opens, a thread pool's
    on demand): :meth:`raise_new` is called now and then; a new thread runs at an ordinary
    priority until the next call, ``every_s`` at most.
    """

    def __init__(
        self,
        every_s: float = 1.0,
        priority: int = BASE_FIFO_PRIORITY,
        ordinary: tuple[str, ...] = (),
    ) -> None:
        """``ordinary``: names of Python threads left at (or put back to) an ordinary priority.

        With ``ordinary`` given, the threads raised do not hand their priority down: a thread
        they start begins at an ordinary priority (SCHED_RESET_ON_FORK) and is raised at the
        next :meth:`raise_new` unless it is one of ``ordinary``; so a thread pool's new worker
        never runs its first jobs at a real-time priority.
        """
        self.every_s = every_s
        self.priority = priority
        self.ordinary = ordinary
        self.lowered: dict[int, str] = {}
        """Thread id -> its name, for each thread put back to an ordinary priority."""
        self.raised: dict[int, str] = {}
        """Thread id -> its name, for each thread this raised."""
        self.refused = False
        """The kernel refused (no root, no CAP_SYS_NICE): nothing is asked again."""
        self._next_s = float("-inf")

    def raise_new(self, now_s: float) -> int:
        """Raise the threads at an ordinary priority (at most every ``every_s``); how many now."""
        if self.refused or now_s < self._next_s or not hasattr(os, "sched_setscheduler"):
            return 0
        self._next_s = now_s + self.every_s
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            self.refused = True  # not Linux's /proc
            return 0
        keep = self._ordinary_tids()
        policy = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if self.ordinary else 0)
        n = 0
        for tid in tids:
            if tid in keep:
                self._lower(tid, keep[tid])
                continue
            try:
                if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                    continue  # real-time already (a clock at FIFO_PRIORITY, or raised before)
                os.sched_setscheduler(tid, policy, os.sched_param(self.priority))
            except PermissionError:
                self.refused = True
                return n
            except OSError:
                continue  # the thread ended meanwhile
            try:
                self.raised[tid] = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            except OSError:
                self.raised[tid] = "?"
            n += 1
        return n

    def _ordinary_tids(self) -> dict[int, str]:
        if not self.ordinary:
            return {}
        return {t.native_id: t.name for t in threading.enumerate()
                if t.native_id is not None and t.name.startswith(self.ordinary)}  # fmt: skip

    def _lower(self, tid: int, name: str) -> None:
        try:
            if os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER:
                return
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            self.lowered[tid] = name
        except OSError:
            pass  # ended meanwhile

    def keep_raising(self, stop: threading.Event) -> threading.Thread:
        """A thread that calls :meth:`raise_new` every ``every_s`` until ``stop``.

        For a process with no periodic thread of its own to call it (the web process).
        """

        def run() -> None:
            while True:
                self.raise_new(time.monotonic())
                if self.refused or stop.wait(self.every_s):
                    return

        thread = threading.Thread(target=run, name="octscan-realtime", daemon=True)
        thread.start()
        return thread

    def describe(self) -> str:
        """What it got, in words (the process's start line)."""
        if self.refused:
            return "threads at an ordinary priority (a real-time one not allowed)"
        text = f"{len(self.raised)} threads at real-time priority {self.priority}"
        if self.ordinary:
            text += f" (not {', '.join(self.ordinary)})"
        return text


def set_process_nice(nice: int) -> str:
    """Set the calling thread's niceness, which the threads it starts later inherit (Linux).

    Called first thing in a process, before its threads start (zenoh's included), it sets the
    whole process's. Raising priority (a negative nice) needs root or CAP_SYS_NICE: without, it
    stays as it was. Returns what it got, in words.
    """
    if not hasattr(os, "setpriority"):
        return "normal"
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except (PermissionError, OSError):
        return f"nice {os.getpriority(os.PRIO_PROCESS, 0)} (nice {nice} not allowed)"
    return f"nice {nice}"


def scheduling() -> str:
    """The calling thread's scheduling, in words: ``SCHED_FIFO 10``, ``normal, nice -5``."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    nice = os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else 0
    return f"normal, nice {nice}"


def normal_scheduling() -> None:
    """Back to the ordinary scheduling policy, if this process was started at a real-time one.

    A worker process started by a real-time thread (the controller's, the twin's) inherits its
    policy: its heavy work must not run above the browser and the web process.
    """
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
