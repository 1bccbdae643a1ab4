"""Soak benchmark of the service: minutes of scans with viewers; loop, memory, gaps, recordings.

    .venv/bin/python bench/bench_soak.py [--minutes 30] [--viewers 10] [--window-minutes W]
                                         [--keep] [--json out.json]

An ``octscan demo`` process (the service; the real-time twin is its child process, an
``octscan bridge-sim`` started by ``BridgeProcess``: camera 30 Hz JPEG 640 x 480, OCT 50 Hz)
runs the paper's circle scan after scan for ``--minutes`` (the preset circle, as bench_service's
``ScanDriver``, one way round then the other to unwind alpha, the direction chosen by alpha so that
a failed scan does not send the next one into alpha's limit, a latched fault acknowledged:
:class:`SoakDriver`; the last scan runs to its end), after a warm-up scan (up to three, until one
is done), with ``--viewers`` viewers connected the whole time. A viewer holds ``/ws/frames``,
``/ws/bscans`` and ``/ws/telemetry`` (a child process, asyncio, one task per socket, with the
bearer token and the service's own Origin and its flow control, ``?window=2``, each message
acknowledged once read, as the console's page does); unlike bench_service's
viewers it keeps running counts (seq gaps, latency) rather than every message, so that half an
hour of ten viewers stays small.

**Control loop**: one telemetry socket in this process (bench_service's ``TelemetryMeter``:
one message per control step, ``time_s`` the loop's wall clock, ``step`` its counter). Per
scan, each full second from the scan's first step counts the steps stamped in it (by the step
counter: a message the meter missed still counts), as bench_service does; over the soak:
median, p1, p99 and min of those counts, and the same per window (``--window-minutes``, default
a sixth of the soak: 5 min of 30), the last window's median over the first's being the
"steady" figure. **Jitter**: the interval between the ``time_s`` stamps of consecutive steps
(step n and n + 1 both received, same scan) during scans: p50, p99, max.

**Memory**: VmRSS (``/proc/<pid>/status``) of the ``octscan demo`` process and of its
descendants ("twin": the twin, the controller, the workers; also each kind apart) every 10 s
from the end of the warm-up scan; start, end, max, growth (end - start), the windowed growth
(the last sixth's median less the first's) and the least-squares slope in MB/hour (MB = 2^20
bytes), for the service, the twin and both. The target is the windowed growth: what the
processes keep from one end of the soak to the other. A single sample holds the work in progress
as well (a report being rendered: the report worker 83 -> 240 MB and back within minutes; the
running scan's B-scans in the web process), and end - start, two such samples, swung by
hundreds of MB between runs of the same code (reported beside it, with the slope).

**Sequence gaps**: ``GET /api/streams``'s ``seq_gaps`` per bridge stream at the start and the
end (messages the twin numbered that never reached the service); and each viewer's own gaps in
the seq of the ``/ws/bscans`` and ``/ws/frames`` headers. The service sends a WebSocket client
the newest message when the client is ready for one (``stream_newest``: ``NewestTaker``, the
loop never waits on a viewer), so a viewer's gaps are frames the service skipped for a slow
client, not losses: reported, not a target.

**Recordings**: every scan run (warm-up included) must be listed by ``GET /api/scans``, and its
``scan.mcap`` must exist and read back through ``octscan.controller.recording.read_recording``
with B-scans in it (the last one decoded as a protocol message); read after the soak, off the
clock. A recording missing, unreadable or without B-scans is *lost*.

**Targets**, exit status 1 if one is missed: memory growth (service + twin, windowed) < 50 MB; no
``oct/bscan`` gap at the service over the soak; no recording lost; the last window's loop
median >= 0.95 x the first window's. Exit status 1 as well if the soak stopped early (the service
refused ``MAX_CONSECUTIVE_ERRORS`` scans in a row, each after a wait for its bridge). Reported
as well: scans done / failed and why, faults acknowledged, scan durations per window, the CPU
of the service and the twin, the load average (other jobs on the machine are noise in every
figure), the service's events (gaps, errors). A line a minute on stderr shows the progress.
"""

from __future__ import annotations

import argparse
import array
import asyncio
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import (  # noqa: E402
    SCAN_KEYS,
    SCAN_STATES,
    ScanDriver,
    TelemetryMeter,
    Viewers,
    _auth,
    _children,
    _free_port,
    _own_cpu_s,
    cpu_snapshot,
    cpu_use,
    start_demo,
    stop_demo,
)
from octscan.client import ApiError  # noqa: E402

GROWTH_MAX_MB = 50.0
LOOP_LAST_OVER_FIRST_MIN = 0.95
BSCAN_STREAM = "oct/bscan"
BSCAN_TOPIC = f"/{BSCAN_STREAM}"
MEMORY_PERIOD_S = 10.0
PROGRESS_PERIOD_S = 60.0
MAX_CONSECUTIVE_ERRORS = 5
"""Scans in a row refused by the API (not a scan that failed: a request that did), each
followed by a wait for the bridge of up to ``BRIDGE_WAIT_S``: the soak stops, the service being
unusable."""
BRIDGE_WAIT_S = 60.0
KB_PER_MB = 1024.0
ALPHA_SPLIT_RAD = 0.0
"""A scan goes forward below this alpha, reversed above (:class:`SoakDriver`)."""
WARM_UP_TRIES = 3
"""Warm-up scans until one is done (its caches warm), at most."""


def _q(values: Any, q: float, digits: int = 2) -> float | None:
    v = np.asarray(values, dtype=float)
    return None if v.size == 0 else round(float(np.percentile(v, q)), digits)


def _ms_stats(values_ms: Any) -> dict[str, Any]:
    v = np.asarray(values_ms, dtype=float)
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "p50_ms": _q(v, 50), "p95_ms": _q(v, 95), "p99_ms": _q(v, 99),
            "max_ms": round(float(v.max()), 2)}  # fmt: skip


# -- the viewers (child process) ------------------------------------------------------------------
class _SocketStats:
    """Running counts of one viewer socket (no per-message list but the latencies, 4 bytes each)."""

    def __init__(self) -> None:
        self.reset()
        self.error: str | None = None

    def reset(self) -> None:
        self.received = 0
        self.seq_gaps = 0
        self.seq_resets = 0
        self.last_seq: int | None = None
        self.last_scan: str | None = None
        self.bytes = 0
        self.latency_ms = array.array("f")
        self.t0 = time.monotonic()

    def seq(self, seq: int) -> None:
        if self.last_seq is not None:
            if seq > self.last_seq + 1:
                self.seq_gaps += seq - self.last_seq - 1
            elif seq <= self.last_seq:
                self.seq_resets += 1
        self.last_seq = seq

    def summary(self) -> dict[str, Any]:
        wall_s = time.monotonic() - self.t0
        offered = self.received + self.seq_gaps
        return {
            "received": self.received,
            "rate_hz": round(self.received / wall_s, 2) if wall_s > 0 else None,
            "seq_gaps": self.seq_gaps,
            "gap_fraction": round(self.seq_gaps / offered, 4) if offered else None,
            "seq_resets": self.seq_resets,
            "latency": _ms_stats(self.latency_ms),
            "kbytes_per_message": round(self.bytes / self.received / 1e3, 1)
            if self.received else None,
            "error": self.error,
        }  # fmt: skip


VIEWER_WINDOW = 2
"""Each viewer's sockets with the service's flow control, as the console's: at most two
messages unacknowledged. Without it (a soak before it) the service sent as fast as the sockets
took them, ten viewers in one process fell 12-25 s behind, and every image socket failed."""


async def _soak_socket(url: str, kind: str, stats: _SocketStats, origin: str,
                       ready: asyncio.Event) -> None:  # fmt: skip
    from websockets.asyncio.client import connect
    from websockets.typing import Origin

    from octscan.service.app import unpack

    try:
        async with connect(url, max_size=None, origin=Origin(origin),
                           additional_headers=_auth()) as ws:  # fmt: skip
            ready.set()
            while True:
                message = await ws.recv()
                t_ns = time.time_ns()
                stats.received += 1
                stats.bytes += len(message)
                if kind == "telemetry":
                    m = json.loads(message)
                    step, scan = m.get("step"), m.get("scan_id")
                    if scan is not None and step is not None:
                        if scan != stats.last_scan:  # a new scan: its steps start again
                            stats.last_scan, stats.last_seq = scan, None
                        stats.seq(int(step))
                else:
                    header, _ = unpack(message if isinstance(message, bytes) else message.encode())
                    stats.seq(int(header["seq"]))
                    stats.latency_ms.append((t_ns - int(header["stamp_ns"])) * 1e-6)
                await ws.send("1")  # acknowledged: the service's flow control (?window=)
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # the socket closed or failed: counted as such in the summary
        stats.error = f"{type(exc).__name__}: {exc} (after {stats.received} messages)"
        ready.set()


async def _soak_viewers_main(base_ws: str, n: int) -> None:
    """Connect, print ``ready``; then ``reset`` zeroes the counts, ``stop`` prints the summary."""
    kinds = ("frames", "bscans", "telemetry")
    origin = base_ws.replace("ws://", "http://", 1)
    stats = [{k: _SocketStats() for k in kinds} for _ in range(n)]
    tasks, events = [], []
    for i in range(n):
        for kind in kinds:
            ev = asyncio.Event()
            events.append(ev)
            url = f"{base_ws}/ws/{kind}?window={VIEWER_WINDOW}"
            coro = _soak_socket(url, kind, stats[i][kind], origin, ev)
            tasks.append(asyncio.create_task(coro))
    await asyncio.wait_for(asyncio.gather(*(e.wait() for e in events)), 60.0)
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    cpu0, t0 = _own_cpu_s(), time.monotonic()
    while True:
        line = (await loop.run_in_executor(None, sys.stdin.readline)).strip()
        if line == "reset":
            for per_viewer in stats:
                for s in per_viewer.values():
                    s.reset()
            cpu0, t0 = _own_cpu_s(), time.monotonic()
            print("ok", flush=True)
            continue
        break  # "stop", or the parent closed stdin
    cpu, wall = _own_cpu_s() - cpu0, time.monotonic() - t0
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    result = {
        "per_viewer": [{k: s.summary() for k, s in v.items()} for v in stats],
        "cpu_pct": round(100 * cpu / wall, 1) if wall > 0 else None,
        "wall_s": round(wall, 1),
    }
    print(json.dumps(result), flush=True)


class SoakViewers(Viewers):
    """bench_service's Viewers, running this file's counting child; ``reset`` zeroes counts."""

    def __init__(self, base_ws: str, n: int) -> None:
        import subprocess

        cmd = [sys.executable, __file__, "--viewers-child", base_ws, "--viewers", str(n)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self._readline(90.0)
        if line != "ready":
            self.close()
            raise RuntimeError(f"the viewers did not connect: {line!r}")

    def reset(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.write("reset\n")
            self.proc.stdin.flush()
        if self._readline(30.0) != "ok":
            raise RuntimeError("the viewers did not reset")


def _worst(rows: list[dict[str, Any]], key: str) -> float | None:
    """The largest latency figure ``key`` over the viewers; None without latencies (telemetry)."""
    values = [r["latency"][key] for r in rows if r["latency"].get(key) is not None]
    return max(values, default=None)


def viewers_summary(data: dict[str, Any]) -> dict[str, Any]:
    per_viewer = data["per_viewer"]
    out: dict[str, Any] = {"viewers": len(per_viewer), "viewer_process_cpu_pct": data["cpu_pct"]}
    for kind in ("frames", "bscans", "telemetry"):
        rows = [v[kind] for v in per_viewer]
        gaps = [r["seq_gaps"] for r in rows]
        out[kind] = {
            "rate_hz_min": min((r["rate_hz"] or 0.0) for r in rows),
            "rate_hz_max": max((r["rate_hz"] or 0.0) for r in rows),
            "seq_gaps_total": sum(gaps),
            "seq_gaps_per_viewer": gaps,
            "gap_fraction_max": max((r["gap_fraction"] or 0.0) for r in rows),
            "seq_resets_total": sum(r["seq_resets"] for r in rows),
            "worst_latency_p50_ms": _worst(rows, "p50_ms"),
            "worst_latency_p99_ms": _worst(rows, "p99_ms"),
            "sockets_failed": [r["error"] for r in rows if r["error"]],
        }
    out["per_viewer"] = per_viewer
    return out


def viewers_child(base_ws: str, n: int) -> int:
    asyncio.run(_soak_viewers_main(base_ws, n))
    return 0


# -- memory (/proc) -------------------------------------------------------------------------------
def _status_kb(pid: int) -> dict[str, int]:
    out: dict[str, int] = {}
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return out
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def _descendants(pid: int) -> list[int]:
    """Children, their children and so on (the controller's report worker is a grandchild)."""
    out, todo = [], _children(pid)
    while todo:
        child = todo.pop()
        out.append(child)
        todo += _children_or_none(child)
    return out


def _children_or_none(pid: int) -> list[int]:
    try:
        return _children(pid)
    except OSError:  # gone meanwhile
        return []


def _process_name(pid: int) -> str:
    """What a descendant is: ``bridge-sim``, ``controller``, a worker's name, else its argv[0]."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "gone"
    for word in ("bridge-sim", "controller", "serve", "demo"):
        if word in argv:
            return word
    for arg in argv:
        if arg.startswith("octscan-worker-") or "multiprocessing" in arg:
            return "worker"
    return Path(argv[0]).name if argv and argv[0] else "?"


def memory_sample(pid: int, t0: float) -> dict[str, Any]:
    """RSS [MB] of the service (``pid``) and of its descendants (the twin, the controller, the
    workers; ``twin_mb`` is their sum, ``by_process`` each kind's), at ``t - t0`` [s]."""
    own = _status_kb(pid)
    by_process: dict[str, float] = {}
    kids = _descendants(pid)
    for kid in kids:
        name = _process_name(kid)
        by_process[name] = by_process.get(name, 0.0) + _status_kb(kid).get("VmRSS", 0) / KB_PER_MB
    service = own.get("VmRSS", 0) / KB_PER_MB
    twin = sum(by_process.values())
    return {"t_s": round(time.monotonic() - t0, 1), "service_mb": round(service, 2),
            "twin_mb": round(twin, 2), "total_mb": round(service + twin, 2),
            "service_hwm_mb": round(own.get("VmHWM", 0) / KB_PER_MB, 2), "children": len(kids),
            "by_process": {k: round(v, 2) for k, v in sorted(by_process.items())},
            "load_1min": round(os.getloadavg()[0], 2)}  # fmt: skip


class MemorySampler:
    """``memory_sample`` every ``MEMORY_PERIOD_S`` on a thread; the first one at once."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.t0 = time.monotonic()
        self.samples = [memory_sample(pid, self.t0)]
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(MEMORY_PERIOD_S):
            s = memory_sample(self.pid, self.t0)
            with self._lock:
                self.samples.append(s)

    def latest(self) -> dict[str, Any]:
        with self._lock:
            return dict(self.samples[-1])

    def stop(self) -> list[dict[str, Any]]:
        """The last sample taken now (the soak's end), and all of them."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.samples.append(memory_sample(self.pid, self.t0))
        return list(self.samples)


def _series_summary(t_h: np.ndarray, mb: np.ndarray) -> dict[str, Any]:
    """Start, end, max, growth (end - start), the slope, and the windowed growth: the median
    of the last sixth of the samples (at least 3) less that of the first sixth. RSS swings by
    tens of MB within a minute (a report rendered, a scan's B-scans let go), so two single
    samples make a noisy growth; the windowed one is the target's (see the module's doc)."""
    slope = float(np.polyfit(t_h, mb, 1)[0]) if len(mb) > 2 and np.ptp(t_h) > 0 else None
    w = max(3, len(mb) // 6)
    windowed = float(np.median(mb[-w:]) - np.median(mb[:w])) if len(mb) >= 2 * w else None
    return {
        "start_mb": round(float(mb[0]), 1),
        "end_mb": round(float(mb[-1]), 1),
        "max_mb": round(float(mb.max()), 1),
        "growth_mb": round(float(mb[-1] - mb[0]), 1),
        "window_growth_mb": None if windowed is None else round(windowed, 1),
        "slope_mb_per_h": None if slope is None else round(slope, 1),
    }


def memory_summary(samples: list[dict[str, Any]]) -> dict[str, Any]:
    t_h = np.array([s["t_s"] for s in samples]) / 3600.0
    out: dict[str, Any] = {"samples": len(samples), "period_s": MEMORY_PERIOD_S}
    for part in ("service", "twin", "total"):
        out[part] = _series_summary(t_h, np.array([s[f"{part}_mb"] for s in samples]))
    names = sorted({n for s in samples for n in s.get("by_process", {})})
    out["by_process"] = {
        name: _series_summary(
            t_h, np.array([s.get("by_process", {}).get(name, 0.0) for s in samples])
        )  # fmt: skip
        for name in names
    }
    out["service_hwm_end_mb"] = samples[-1]["service_hwm_mb"]
    out["load_1min_median"] = _q([s["load_1min"] for s in samples], 50)
    out["load_1min_max"] = max(s["load_1min"] for s in samples)
    return out


# -- the control loop -----------------------------------------------------------------------------
def _per_scan(samples: list) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(time_s, step) of each scan's stepping messages, in time order."""
    rows: dict[str, list[tuple[float, int]]] = {}
    for r in samples:
        if r[1] is not None and r[2] in SCAN_STATES and r[3] is not None:
            rows.setdefault(str(r[1]), []).append((float(r[0]), int(r[3])))
    out = {}
    for scan_id, rr in rows.items():
        rr.sort()
        out[scan_id] = (np.array([x[0] for x in rr]), np.array([x[1] for x in rr], dtype=int))
    return out


def _seconds(t: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """bench_service's count: (start [s], steps) of each full second from the scan's first step."""
    edges = t[0] + np.arange(0.0, np.floor(t[-1] - t[0]) + 1.0)
    s = step[np.searchsorted(t, edges, side="left") - 1]
    s[0] = step[0] - 1  # the scan's first step opens the first second
    return edges[:-1], np.diff(s)


def _rate_stats(counts: Any) -> dict[str, Any]:
    c = np.asarray(counts, dtype=float)
    if c.size == 0:
        return {"seconds_counted": 0}
    return {"seconds_counted": int(c.size), "median_hz": float(np.median(c)),
            "p1_hz": _q(c, 1, 1), "p99_hz": _q(c, 99, 1), "min_hz": float(c.min()),
            "mean_hz": round(float(c.mean()), 2)}  # fmt: skip


def loop_summary(
    samples: list, scans: list[dict[str, Any]], t0_s: float, t1_s: float, window_s: float
) -> dict[str, Any]:
    """Per-second counts and step intervals of the soak's scans, overall and per window.

    ``t0_s``, ``t1_s``: the soak's wall clock span (``time.time()``, as the telemetry's
    ``time_s``); it is cut in ``round(span / window_s)`` equal windows.
    """
    ids = {s["id"] for s in scans}
    per_scan = {k: v for k, v in _per_scan(samples).items() if k in ids}
    n_windows = max(1, round((t1_s - t0_s) / window_s))
    width_s = (t1_s - t0_s) / n_windows

    def window(x: np.ndarray) -> np.ndarray:
        return np.clip(((x - t0_s) // width_s).astype(int), 0, n_windows - 1)

    sec_t, sec_n, int_t, int_ms, missed = [], [], [], [], 0
    between_ms: list[float] = []
    last_end: float | None = None
    for t, step in sorted(per_scan.values(), key=lambda v: v[0][0]):
        if len(t) < 2:
            continue
        missed += int(np.sum(np.maximum(np.diff(step) - 1, 0)))
        a, n = _seconds(t, step)
        sec_t.append(a)
        sec_n.append(n)
        consecutive = np.diff(step) == 1
        int_t.append(t[1:][consecutive])
        int_ms.append(np.diff(t)[consecutive] * 1e3)
        if last_end is not None:
            between_ms.append((t[0] - last_end) * 1e3)
        last_end = float(t[-1])
    if not sec_t:
        return {"seconds_counted": 0}
    st, sn = np.concatenate(sec_t), np.concatenate(sec_n)
    it, im = np.concatenate(int_t), np.concatenate(int_ms)
    reported = [float(r[4]) for r in samples if r[1] in ids and r[2] in SCAN_STATES]
    step_ms = [float(r[5]) for r in samples if r[1] in ids and r[5] is not None]
    durations = np.array([s["duration_s"] for s in scans], dtype=float)
    starts = np.array([s["started_at_s"] for s in scans], dtype=float)
    windows = []
    for w in range(n_windows):
        in_w = window(st) == w
        in_i = window(it) == w
        in_s = window(starts) == w
        windows.append({
            "from_min": round(w * width_s / 60, 2), "to_min": round((w + 1) * width_s / 60, 2),
            **_rate_stats(sn[in_w]),
            "interval_p50_ms": _q(im[in_i], 50), "interval_p99_ms": _q(im[in_i], 99),
            "scans": int(np.sum(in_s)),
            "scan_duration_median_s": _q(durations[in_s], 50),
        })  # fmt: skip
    first, last = windows[0].get("median_hz"), windows[-1].get("median_hz")
    return {
        **_rate_stats(sn),
        "per_second_counts": [int(x) for x in sn],
        "interval": _ms_stats(im)
        | {
            "over_30ms": int(np.sum(im > 30.0)),
            "over_40ms": int(np.sum(im > 40.0)),
        },
        "window_s": round(width_s, 1),
        "windows": windows,
        "last_over_first_window": round(last / first, 3) if first and last is not None else None,
        "service_loop_hz_median": _q(reported, 50, 1),
        "telemetry_steps_missed_by_meter": missed,
        "step_compute": _ms_stats(step_ms),
        "between_scans": _ms_stats(between_ms),
    }


# -- streams, scans, recordings -------------------------------------------------------------------
def streams_delta(start: dict[str, Any], end: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for name, e in sorted(end.items()):
        s = start.get(name, {})
        out[name] = {
            "seq_gaps_start": s.get("seq_gaps", 0), "seq_gaps_end": e.get("seq_gaps", 0),
            "seq_gaps_soak": e.get("seq_gaps", 0) - s.get("seq_gaps", 0),
            "received_soak": e.get("received", 0) - s.get("received", 0),
            "rejected_end": e.get("rejected_malformed", 0) + e.get("rejected_version", 0),
            "rate_hz_end": e.get("rate_hz"),
        }  # fmt: skip
    return out


def check_recording(path: Path, steps: int) -> dict[str, Any]:
    """Does ``scan.mcap`` read back through the project's reader, with B-scans?"""
    from octscan.controller.recording import read_recording, recording_summary

    if not path.is_file():
        return {"exists": False, "lost": True, "problem": "no scan.mcap"}
    out: dict[str, Any] = {"exists": True, "mb": round(path.stat().st_size / 2**20, 2)}
    try:
        topics: Counter[str] = Counter()
        last_bscan = None
        for m in read_recording(path):
            topics[m.topic] += 1
            if m.topic == BSCAN_TOPIC:
                last_bscan = m
        if last_bscan is not None:
            last_bscan.bridge_message()  # the CDR decodes as a B-scan
        summary = recording_summary(path)
    except Exception as exc:  # anything the reader or the decoder raises: unreadable
        return out | {"lost": True, "problem": f"{type(exc).__name__}: {exc}"}
    bscans = topics.get(BSCAN_TOPIC, 0)
    return out | {
        "lost": bscans == 0,
        "problem": None if bscans else "no B-scan in it",
        "messages": sum(topics.values()),
        "bscans": bscans,
        "bscans_over_steps": round(bscans / steps, 3) if steps else None,
        "closed_cleanly": summary["closed_cleanly"],
        "end": summary["end"],
    }


def recordings_summary(
    scans: list[dict[str, Any]], listed: list[dict[str, Any]], scans_dir: Path
) -> dict[str, Any]:
    by_id = {s["id"]: s for s in listed}
    checked = []
    for s in scans:
        r = check_recording(scans_dir / s["id"] / "scan.mcap", int(s["steps"]))
        listing = by_id.get(s["id"])
        checked.append(
            {
                "id": s["id"],
                "state": s["state"],
                "listed": listing is not None,
                "listed_state": None if listing is None else listing["state"],
                **r,
            }
        )
    lost = [c for c in checked if c["lost"]]
    ratios = [c["bscans_over_steps"] for c in checked if c.get("bscans_over_steps") is not None]
    return {
        "scans": len(scans),
        "done": sum(s["state"] == "done" for s in scans),
        "failed": sum(s["state"] != "done" for s in scans),
        "failed_reasons": dict(Counter(s["reason"] for s in scans if s["state"] != "done")),
        "listed_by_api": sum(c["listed"] for c in checked),
        "not_listed": [c["id"] for c in checked if not c["listed"]],
        "lost": len(lost),
        "lost_list": [{k: c.get(k) for k in ("id", "state", "problem")} for c in lost],
        "not_closed_cleanly": sum(not c.get("closed_cleanly", False) for c in checked),
        "bscans_over_steps_min": min(ratios, default=None),
        "recording_mb_median": _q([c["mb"] for c in checked if "mb" in c], 50, 1),
        "recordings_mb_total": round(sum(c.get("mb", 0.0) for c in checked), 1),
        "per_scan": checked,
    }


# -- the bench ------------------------------------------------------------------------------------
class SoakDriver(ScanDriver):
    """bench_service's ScanDriver, its direction chosen by alpha, faults acknowledged.

    ScanDriver alternates the direction by count, which holds while every scan is done; after
    one that is not (a fault under load, an abort) the parity sends the next circle the wrong
    way round, into alpha's limit, and every scan after it is stuck. Here a scan goes forward
    (alpha winding up, -3.14 -> 3.28 rad) when alpha < ``ALPHA_SPLIT_RAD`` and reversed
    otherwise, alpha being the idle telemetry's ``q[0]`` (``GET /api/status``); on a clean run
    this is ScanDriver's alternation. A latched fault (``fault_latched``) is acknowledged
    (``POST /api/fault/ack``) before the next scan, and counted.
    """

    def __init__(self, api: Any) -> None:
        super().__init__(api)
        self.acknowledged: list[dict[str, Any]] = []

    def scan(self) -> dict[str, Any]:
        status = self.api.status()
        if status.get("fault_latched"):
            self.acknowledged.append(
                {"latched": status["fault_latched"], **self.api.acknowledge_faults()}
            )
            status = self.api.status()
        q = (status.get("telemetry") or {}).get("q")
        alpha = None if not q else float(q[0])
        if alpha is not None:
            self.count = 0 if alpha < ALPHA_SPLIT_RAD else 1  # ScanDriver reverses odd counts
        reverse = bool(self.count % 2)
        return super().scan() | {"reversed": reverse, "alpha_before_rad": alpha}


def _scan_or_error(driver: SoakDriver) -> dict[str, Any] | str:
    try:
        return driver.scan()
    except ApiError as exc:
        return f"{exc.status_code}: {exc.detail}"


def soak(
    driver: SoakDriver, meter: TelemetryMeter, memory: MemorySampler, seconds: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Scans back to back for ``seconds`` (the last one to its end); a line a minute on stderr."""
    scans: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    t0 = time.monotonic()
    deadline, next_note, in_a_row = t0 + seconds, t0 + PROGRESS_PERIOD_S, 0
    while time.monotonic() < deadline:
        result = _scan_or_error(driver)
        if isinstance(result, str):
            t_min = round((time.monotonic() - t0) / 60, 2)
            in_a_row += 1
            if in_a_row >= MAX_CONSECUTIVE_ERRORS:
                errors.append({"t_min": t_min, "error": result, "bridge_wait_s": None})
                print(f"bench_soak: {in_a_row} scans refused in a row, stopping: {result}",
                      file=sys.stderr, flush=True)  # fmt: skip
                break
            time.sleep(1.0)
            waited = time.monotonic()
            try:  # a bridge lost for a while (a busy machine): wait for it, as an operator would
                driver.api.wait_for_bridge(timeout_s=BRIDGE_WAIT_S)
            except ApiError:
                pass
            wait_s = round(time.monotonic() - waited, 1)
            errors.append({"t_min": t_min, "error": result, "bridge_wait_s": wait_s})
            continue
        in_a_row = 0
        scans.append(result)
        now = time.monotonic()
        if now >= next_note:
            next_note += PROGRESS_PERIOD_S
            recent = [r for r in meter.take()[-3000:] if r[2] in SCAN_STATES]
            hz = _q([r[4] for r in recent], 50, 1)
            m = memory.latest()
            failed = sum(s["state"] != "done" for s in scans)
            print(
                f"bench_soak: {(now - t0) / 60:5.1f} min, {len(scans)} scans ({failed} not "
                f"done), loop_hz ~{hz}, RSS service {m['service_mb']:.0f} MB + twin "
                f"{m['twin_mb']:.0f} MB, load {m['load_1min']}",
                file=sys.stderr,
                flush=True,
            )
    return scans, errors


def _get_json(port: int, path: str) -> Any:
    import httpx

    response = httpx.get(f"http://127.0.0.1:{port}{path}", headers=_auth(), timeout=10.0)
    response.raise_for_status()
    return response.json()


def bench(
    minutes: float, n_viewers: int, window_minutes: float, keep: bool, console: bool = False
) -> dict[str, Any]:
    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-soak-"))
    demo, api, log = start_demo(tmp, port, "--set", "service.viser_port=0")
    base_ws = f"ws://127.0.0.1:{port}"
    meter: TelemetryMeter | None = None
    viewers: SoakViewers | None = None
    memory: MemorySampler | None = None
    browser: Any = None
    console_stats: dict[str, Any] | None = None
    finished = False
    try:
        if console:
            # Chromium on the console (bench_console_load's: 1280 x 800, Operate tab, logged in
            # by the demo's link as the operator); it takes the lease, the script takes it over.
            from bench_console_load import Console

            browser = Console(f"http://127.0.0.1:{port}", os.environ["OCTSCAN_TOKEN"])
        api.take_control(takeover=True)
        meter = TelemetryMeter(base_ws)
        viewers = SoakViewers(base_ws, n_viewers) if n_viewers > 0 else None
        driver = SoakDriver(api)
        # The first frame, numba's caches, the report's first figure: until one scan is done.
        warm_ups = [driver.scan()]
        while warm_ups[-1]["state"] != "done" and len(warm_ups) < WARM_UP_TRIES:
            warm_ups.append(driver.scan())
        if viewers is not None:
            viewers.reset()
        streams0 = api.streams()
        memory = MemorySampler(demo.pid)
        cpu0 = cpu_snapshot(demo.pid)
        t0_s, t0 = time.time(), time.monotonic()
        scans, errors = soak(driver, meter, memory, minutes * 60.0)
        t1_s, elapsed_s = time.time(), time.monotonic() - t0
        cpu1 = cpu_snapshot(demo.pid)
        memory_samples = memory.stop()
        memory = None
        streams1 = api.streams()
        viewer_data = viewers.stop() if viewers is not None else None
        viewers = None
        listed = api.scans()
        events = _get_json(port, "/api/events")  # no client method for it
        samples = meter.take()
        if browser is not None:
            console_stats = {**browser.stats(), "errors": list(browser.errors)}
        finished = True
    finally:
        if browser is not None:
            browser.close()
        if memory is not None:
            memory.stop()
        if viewers is not None:
            viewers.close()
        try:
            api.abort()
        except ApiError:
            pass  # no scan was running
        if meter is not None:
            meter.close()
        api.close()
        stop_demo(demo)
        log.close()
        if not finished and not keep:
            shutil.rmtree(tmp, ignore_errors=True)
    try:
        all_scans = [*warm_ups, *scans]
        recordings = recordings_summary(all_scans, listed, tmp / "scans")
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)

    loop = loop_summary(samples, scans, t0_s, t1_s, window_minutes * 60.0)
    mem = memory_summary(memory_samples)
    for part in ("service", "twin", "total"):  # a scan's share: what a scan leaves behind, if any
        mem[part]["growth_mb_per_scan"] = round(mem[part]["growth_mb"] / max(len(scans), 1), 2)
    streams = streams_delta(streams0, streams1)
    bscan_gaps = streams.get(BSCAN_STREAM, {}).get("seq_gaps_soak")
    event_kinds = Counter(str(e.get("kind")) for e in events)
    ratio = loop.get("last_over_first_window")
    checks = {
        "memory_growth": (
            mem["total"]["window_growth_mb"] is not None
            and mem["total"]["window_growth_mb"] < GROWTH_MAX_MB
        ),
        "bscan_stream_gaps": bscan_gaps == 0,
        "recordings_lost": recordings["lost"] == 0,
        "loop_steady": ratio is not None and ratio >= LOOP_LAST_OVER_FIRST_MIN,
        # Not a target: a soak that stopped early (the service refusing scans) did not soak.
        "ran_to_the_end": elapsed_s >= minutes * 60.0,
    }
    return {
        "minutes": minutes,
        "soak_s": round(elapsed_s, 1),
        "viewers_n": n_viewers,
        "cores": os.cpu_count(),
        "kept": str(tmp) if keep else None,
        "warm_up_scans": [{k: w[k] for k in SCAN_KEYS} for w in warm_ups],
        "scans": {
            "soak": len(scans),
            "done": sum(s["state"] == "done" for s in scans),
            "not_done": sum(s["state"] != "done" for s in scans),
            "reasons": dict(Counter(s["reason"] for s in scans)),
            "refused_requests": errors,
            "faults_acknowledged": driver.acknowledged,
            "scan_list": [
                {k: s.get(k) for k in (*SCAN_KEYS, "id", "reversed", "alpha_before_rad")}
                for s in scans
            ],
            "reversed": sum(bool(s.get("reversed")) for s in scans),
            "duration": {
                "p50_s": _q([s["duration_s"] for s in scans], 50),
                "max_s": max((s["duration_s"] for s in scans), default=None),
            },
            "steps_median": _q([s["steps"] for s in scans], 50, 0),
            "path_coverage_min": min(
                (s["path_coverage"] for s in scans if s["path_coverage"] is not None), default=None
            ),
        },  # fmt: skip
        "loop": loop,
        "memory": mem,
        "memory_samples": memory_samples,
        "streams": streams,
        "viewers": None if viewer_data is None else viewers_summary(viewer_data),
        "console": console_stats,
        "recordings": recordings,
        "events": {
            "by_kind": dict(event_kinds),
            "gaps_and_errors": [e for e in events if e.get("kind") in ("gap", "error")],
        },
        "cpu": cpu_use(cpu0, cpu1),
        "targets": {
            "memory_growth_mb_max_exclusive": GROWTH_MAX_MB,
            "bscan_stream_gaps": 0,
            "recordings_lost": 0,
            "loop_last_over_first_window_min": LOOP_LAST_OVER_FIRST_MIN,
        },
        "checks": checks,
        "pass": all(checks.values()),
    }


def summary_text(r: dict[str, Any]) -> str:
    loop, mem, rec, sc = r["loop"], r["memory"], r["recordings"], r["scans"]
    iv = loop.get("interval", {})
    w = loop.get("windows", [{}])
    lines = [
        f"soak {r['soak_s'] / 60:.1f} min, {r['viewers_n']} viewers, {r['cores']} cores, load "
        f"median {mem['load_1min_median']} (max {mem['load_1min_max']})",
        f"scans: {rec['scans']} ({len(r['warm_up_scans'])} warm-up), done {rec['done']}, "
        f"failed {rec['failed']}"
        f" {rec['failed_reasons'] or ''}; soak scans {sc['soak']}, duration p50 "
        f"{sc['duration']['p50_s']} s, max {sc['duration']['max_s']} s; refused requests "
        f"{len(sc['refused_requests'])}, faults acknowledged {len(sc['faults_acknowledged'])}",
        f"loop: per-second steps median {loop.get('median_hz')} / p1 {loop.get('p1_hz')} / p99 "
        f"{loop.get('p99_hz')} / min {loop.get('min_hz')} Hz over {loop.get('seconds_counted')} s"
        f"; service loop_hz median {loop.get('service_loop_hz_median')}",
        f"loop windows ({loop.get('window_s')} s): medians "
        + ", ".join(str(x.get("median_hz")) for x in w)
        + f"; last / first {loop.get('last_over_first_window')}",
        f"step interval: p50 {iv.get('p50_ms')} / p99 {iv.get('p99_ms')} / max {iv.get('max_ms')}"
        f" ms ({iv.get('n')} intervals, {iv.get('over_30ms')} over 30 ms); step compute p50 "
        f"{loop.get('step_compute', {}).get('p50_ms')} ms; between scans p50 "
        f"{loop.get('between_scans', {}).get('p50_ms')} ms",
    ]
    for part in ("service", "twin", "total"):
        m = mem[part]
        lines.append(
            f"RSS {part}: start {m['start_mb']} / end {m['end_mb']} / max {m['max_mb']} MB, "
            f"growth {m['growth_mb']} MB ({m['growth_mb_per_scan']} MB per scan), windowed "
            f"{m['window_growth_mb']} MB, slope {m['slope_mb_per_h']} MB/h"
        )
    for name, m in r["memory"].get("by_process", {}).items():
        lines.append(
            f"RSS of {name}: start {m['start_mb']} / end {m['end_mb']} / max {m['max_mb']} MB, "
            f"growth {m['growth_mb']} MB, windowed {m['window_growth_mb']} MB, slope "
            f"{m['slope_mb_per_h']} MB/h"
        )
    gaps = ", ".join(f"{k} {v['seq_gaps_soak']}" for k, v in r["streams"].items())
    lines.append(f"service seq gaps over the soak: {gaps}")
    v = r["viewers"]
    if v is not None:
        for kind in ("frames", "bscans", "telemetry"):
            k = v[kind]
            lines.append(
                f"viewers {kind}: {k['rate_hz_min']}-{k['rate_hz_max']} Hz, seq gaps total "
                f"{k['seq_gaps_total']} (max fraction {k['gap_fraction_max']})"
                + (
                    ""
                    if kind == "telemetry"
                    else f", latency worst p50 {k['worst_latency_p50_ms']} / p99 "
                    f"{k['worst_latency_p99_ms']} ms"
                )
                + f", sockets failed {len(k['sockets_failed'])}"
            )
        lines.append(f"viewer process CPU {v['viewer_process_cpu_pct']} %")
    lines.append(
        f"recordings: {rec['scans'] - rec['lost']} read back, lost {rec['lost']}, listed by the "
        f"API {rec['listed_by_api']}/{rec['scans']}, not closed cleanly {rec['not_closed_cleanly']}"
        f", B-scans/steps min {rec['bscans_over_steps_min']}, {rec['recording_mb_median']} MB "
        f"each ({rec['recordings_mb_total']} MB in all)"
    )
    cpu = r["cpu"]
    lines.append(f"CPU: service {cpu['service_pct']} %, twin {cpu['twin_pct']} % of one core; "
                 f"events {r['events']['by_kind']}")  # fmt: skip
    lines.append("checks: " + ", ".join(f"{k} {'ok' if ok else 'MISSED'}"
                                        for k, ok in r["checks"].items()))  # fmt: skip
    lines.append("PASS" if r["pass"] else "FAIL")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="of scans after the warm-up")
    parser.add_argument("--viewers", type=int, default=10)
    parser.add_argument("--window-minutes", type=float, default=None,
                        help="loop-rate windows (default: a sixth of --minutes)")  # fmt: skip
    parser.add_argument("--keep", action="store_true", help="keep the demo's directory")
    parser.add_argument(
        "--console",
        action="store_true",
        help="Chromium on the console throughout, besides the viewers",
    )
    parser.add_argument("--json", type=Path, default=None, help="write every figure here")
    parser.add_argument("--viewers-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.viewers_child is not None:
        return viewers_child(args.viewers_child, args.viewers)
    if not args.minutes > 0:
        parser.error("--minutes must be > 0")
    window = args.window_minutes if args.window_minutes is not None else args.minutes / 6.0
    results = bench(args.minutes, args.viewers, window, args.keep, console=args.console)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(summary_text(results))
    return 0 if results["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
