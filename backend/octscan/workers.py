"""Worker processes with time budgets: heavy work that must never share the control loop's GIL.

A report (matplotlib, PNGs) or a path check's dry run takes from a fraction of a second to tens
of seconds of pure Python and numpy. In a thread of the service it holds the GIL that the control
loop and the heartbeat watchdog need; in a process of its own it only shares the machine's cores.
:class:`WorkerProcess` keeps one such process (``spawn``: a fresh interpreter, never a fork of a
process that runs zenoh's threads), sends it one job at a time and waits for the answer within a
budget. A job over its budget is killed with its process, which the next job starts anew.

A job is ``(module, function, kwargs)``, all picklable; the function runs in the worker and its
return value comes back pickled.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import threading
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from octscan.errors import OctscanError


class WorkerError(OctscanError):
    """A job did not give its answer."""


class WorkerTimeout(WorkerError):
    """A job ran past its time budget; its worker process was killed."""


class WorkerFailed(WorkerError):
    """A job raised in the worker (its message and traceback are kept), or the worker died."""

    def __init__(self, message: str, worker_traceback: str = "") -> None:
        super().__init__(message)
        self.worker_traceback = worker_traceback


@dataclass(frozen=True)
class Job:
    """``module.function(**kwargs)``, run in a worker process."""

    module: str
    function: str
    kwargs: dict[str, Any]


def import_modules(names: list[str]) -> None:
    """Import ``names`` (a worker's warm-up: its first real job then pays no import)."""
    for name in names:
        importlib.import_module(name)


WORKER_NICE = 10
"""A background worker's scheduling niceness (reports): below the control loop, the twin and
the web process (its jobs have time budgets; a loaded machine makes them slower, never the
loop)."""


def _serve(
    conn: Connection, nice: int = 0, release_memory: bool = False
) -> None:  # pragma: no cover - in the worker
    """The worker's loop: run each job it is sent, send back ("ok", value) or ("error", ...).

    ``release_memory``: the job's garbage collected and the free heap handed back first.
    """
    from octscan.heap import limit_arenas, return_freed_memory
    from octscan.realtime import normal_scheduling, set_process_nice

    limit_arenas()
    normal_scheduling()  # started by a real-time thread (the controller's, the twin's): not so
    set_process_nice(nice)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        answer: tuple[Any, ...]
        try:
            function = getattr(importlib.import_module(job.module), job.function)
            answer = ("ok", function(**job.kwargs))
        except Exception as exc:
            answer = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
        del job
        if release_memory:
            # Before the answer, so that the memory the caller measures then (max_rss_mb) is
            # what the worker holds, not the job's garbage that glibc would keep resident.
            return_freed_memory(collect=True)
        conn.send(answer)


_HELD: list[bytearray] = []


def hold_mb(mb: int) -> None:
    """Keep ``mb`` MB in the worker until it ends (tests: a job that leaves its worker grown)."""
    block = bytearray(mb << 20)
    block[:: 1 << 12] = b"\1" * len(block[:: 1 << 12])  # touched: resident, not only reserved
    _HELD.append(block)


def churn_mb(mb: int) -> None:
    """Allocate ``mb`` MB in small blocks and free all but one in 64 (tests: a job's garbage).

    As a report's figures and B-scans are freed beside what it keeps: blocks under glibc's mmap
    threshold, in its heap, which cannot shrink from its top past a kept one.
    """
    blocks = [bytearray(64 << 10) for _ in range(mb * 16)]
    for block in blocks:
        block[::4096] = b"\1" * len(block[::4096])
    _HELD.extend(blocks[::64])
    del blocks


DEFAULT_MAX_RSS_MB = 500.0
"""A worker above this after a job is replaced (:class:`WorkerProcess`, ``max_rss_mb``). The
report worker measured 214 MB after its first report and 286 MB after its sixth (``octscan
demo``, circle scans, VmRSS), the path-check worker 231 MB: about twice their settled size."""


class WorkerProcess:
    """One spawned worker process; :meth:`run` sends it a job and waits within a budget.

    Thread-safe: concurrent callers queue for the one worker (a report and a check do not run
    at once in the same worker; give each kind of job a worker of its own).
    """

    def __init__(
        self,
        name: str,
        warm_modules: tuple[str, ...] = (),
        warm_job: Job | None = None,
        start_timeout_s: float = 60.0,
        nice: int = 0,
        max_rss_mb: float | None = DEFAULT_MAX_RSS_MB,
        release_memory: bool = False,
    ) -> None:
        """A worker that imports ``warm_modules``, then runs ``warm_job``, as it starts.

        ``nice``: its scheduling niceness (absolute; :data:`WORKER_NICE` for background work).
        ``max_rss_mb``: after a job that leaves the worker's resident memory above this, the
        worker is replaced by a fresh one (started at once, warmed in the background), as
        Celery's ``worker_max_memory_per_child`` does: what a job's libraries keep (matplotlib's
        caches, a fragmented heap) does not pile up over a day of scans. None: never.
        ``release_memory``: after each job, a full garbage collection and ``malloc_trim``
        before the answer (:func:`octscan.heap.return_freed_memory`): for jobs seconds long that
        free tens of MB (a report). Not for a job answered against a clock: a collection of a
        warmed worker took 120-220 ms (a path check's worker, on a loaded machine).

        Both within ``start_timeout_s``, which is no job's budget: start the worker early
        (:meth:`start`) to keep its start off any caller's clock. The warm job prepares what
        every job needs (a path check's scenario, say); its answer is dropped.
        """
        self.name = name
        self.warm_job = warm_job
        self.warm_modules = warm_modules
        self.start_timeout_s = start_timeout_s
        self.nice = nice
        self._lock = threading.Lock()
        self._process: Any = None
        self._conn: Connection | None = None
        self._warming = 0
        """Warm-up jobs sent whose answers are not read yet."""
        self.max_rss_mb = max_rss_mb
        self.release_memory = release_memory
        self.jobs = 0
        self.timeouts = 0
        self.restarts = 0
        self.recycled = 0
        """Workers replaced for their memory (``max_rss_mb``)."""

    def _ensure(self) -> Connection:
        if self._process is not None and self._process.is_alive() and self._conn is not None:
            return self._conn
        self._kill()
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        process = ctx.Process(target=_serve, args=(child, self.nice, self.release_memory),
                              name=self.name, daemon=True)  # fmt: skip
        process.start()
        child.close()
        self._process, self._conn = process, parent
        self.restarts += 1
        warm = [Job(__name__, "import_modules", {"names": list(self.warm_modules)})]
        warm += [] if self.warm_job is None else [self.warm_job]
        for job in warm:
            parent.send(job)
        self._warming = len(warm)
        return parent

    def start(self) -> None:
        """Start the worker now (and its warm-up) rather than at the first job."""
        with self._lock:
            self._ensure()

    def wait_warm(self) -> None:
        """Start the worker if need be and wait until its warm-up is done.

        Its start's CPU is then spent before a scan rather than beside it. WorkerTimeout past
        ``start_timeout_s``.
        """
        with self._lock:
            self._drain_warm(self._ensure())

    def _drain_warm(self, conn: Connection) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        while self._warming:
            if not conn.poll(max(0.0, deadline - time.monotonic())):
                self.timeouts += 1
                self._kill()
                raise WorkerTimeout(f"{self.name}: the worker did not start within "
                                    f"{self.start_timeout_s:g} s")  # fmt: skip
            conn.recv()  # a warm-up's answer (one that failed fails the real job again)
            self._warming -= 1

    def run(self, job: Job, timeout_s: float) -> Any:
        """Run ``job`` in the worker; its return value.

        Raises:
            WorkerTimeout: no answer within ``timeout_s`` (the worker is killed).
            WorkerFailed: the job raised (message and traceback of the worker), or the worker
                died.
        """
        with self._lock:
            conn = self._ensure()
            try:
                self._drain_warm(conn)
                deadline = time.monotonic() + timeout_s
                conn.send(job)
                self.jobs += 1
                if not conn.poll(max(0.0, deadline - time.monotonic())):
                    self.timeouts += 1
                    self._kill()
                    raise WorkerTimeout(
                        f"{self.name}: {job.function} ran past its budget of {timeout_s:g} s"
                    )
                answer = conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                self._kill()
                raise WorkerFailed(f"{self.name}: the worker process died ({exc!r})") from exc
            self._recycle_if_big()
            if answer[0] == "ok":
                return answer[1]
            raise WorkerFailed(f"{self.name}: {answer[1]}", answer[2])

    def rss_mb(self) -> float | None:
        """The worker process's resident memory (VmRSS), None without one (or off Linux)."""
        process = self._process
        return None if process is None or process.pid is None else process_rss_mb(process.pid)

    def _recycle_if_big(self) -> None:
        if self.max_rss_mb is None:
            return
        rss = self.rss_mb()
        if rss is not None and rss > self.max_rss_mb:
            self.recycled += 1
            self.close_locked()
            self._ensure()  # the next one starts (and warms) now, off the next job's clock

    def _kill(self) -> None:
        process, self._process = self._process, None
        conn, self._conn = self._conn, None
        self._warming = 0
        if conn is not None:
            conn.close()
        if process is not None and process.is_alive():
            process.kill()
            process.join(timeout=5.0)

    def close(self) -> None:
        with self._lock:
            self.close_locked()

    def close_locked(self) -> None:
        """:meth:`close` with the lock held: ask the worker to end, kill it past 2 s."""
        if self._conn is not None and self._process is not None and self._process.is_alive():
            try:
                self._conn.send(None)
                self._process.join(timeout=2.0)
            except (OSError, BrokenPipeError):
                pass
        self._kill()


def process_rss_mb(pid: int) -> float | None:
    """VmRSS of process ``pid`` in MB (2^20 bytes); None if it cannot be read."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None
