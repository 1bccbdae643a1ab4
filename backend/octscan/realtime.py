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
