"""Who computes a lift-and-reconfigure's plan: the stepper itself, or a worker process.

:func:`octscan.control.reconfigure.plan_reconfiguration` is an SLSQP search (141 ms to 1.5 s
measured on a loaded 2-core machine). ``sim run`` may wait for it between two steps
(:class:`InlinePlanner`); the live loop may not (docs/ARCHITECTURE: the real-time loop waits on
its sensors only, nothing heavy runs in its process). :class:`WorkerPlanner` sends the search to
a worker process of its own (:mod:`octscan.workers`, as the reports and the path check are) from
a thread of its own; the loop holds the robot where it is meanwhile and polls once per step
(:meth:`Planner.poll` returns at once), then plays the plan, or resumes Algorithm 1 if there is
none. A search past ``budget_s`` counts as no plan: the scan goes on as without the
reconfiguration (held at the edge, then the stall watch ends it with its reason).
"""

from __future__ import annotations

import threading
from typing import Any, Protocol

from octscan.workers import WORKER_NICE, Job, WorkerError, WorkerProcess

PLAN_MODULE = "octscan.control.reconfigure"
PLAN_FUNCTION = "plan_reconfiguration"


class Planner(Protocol):
    """Computes ``plan_reconfiguration(**kwargs)``; :meth:`poll` gives the answer when ready."""

    def submit(self, kwargs: dict[str, Any]) -> None:
        """Start one search (the last one's answer must have been polled)."""
        ...

    def poll(self) -> tuple[bool, Any]:
        """(ready, the search's answer: (index, plan) or None); never blocks."""
        ...

    def close(self) -> None:
        """Stop what runs the searches."""
        ...


class InlinePlanner:
    """The search on the caller's thread, at :meth:`submit` (``sim run``, the tests)."""

    def __init__(self) -> None:
        self._answer: Any = None

    def submit(self, kwargs: dict[str, Any]) -> None:
        from octscan.control.reconfigure import plan_reconfiguration

        self._answer = plan_reconfiguration(**kwargs)

    def poll(self) -> tuple[bool, Any]:
        return True, self._answer

    def close(self) -> None:
        pass


class WorkerPlanner:
    """The search in a worker process, waited for on a thread of its own (the live loop)."""

    def __init__(self, budget_s: float, on_error: Any = None) -> None:
        """``budget_s``: a search longer than this is killed with its worker (no plan).

        ``on_error(text)``: told when a search failed or ran out of time (the event log).
        """
        self.budget_s = budget_s
        self._on_error = on_error
        self.worker = WorkerProcess(
            "octscan-reconfigure", warm_modules=(PLAN_MODULE,), nice=WORKER_NICE
        )
        self.worker.start()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._answer: tuple[bool, Any] = (True, None)

    def submit(self, kwargs: dict[str, Any]) -> None:
        with self._lock:
            self._answer = (False, None)
        self._thread = threading.Thread(
            target=self._search, args=(kwargs,), name="octscan-reconfigure-wait", daemon=True
        )
        self._thread.start()

    def _search(self, kwargs: dict[str, Any]) -> None:
        answer: Any = None
        try:
            answer = self.worker.run(Job(PLAN_MODULE, PLAN_FUNCTION, kwargs), self.budget_s)
        except WorkerError as exc:
            if self._on_error is not None:
                self._on_error(f"lift-and-reconfigure: no plan ({exc})")
        with self._lock:
            self._answer = (True, answer)

    def poll(self) -> tuple[bool, Any]:
        with self._lock:
            return self._answer

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=self.budget_s + 1.0)
        self.worker.close()
