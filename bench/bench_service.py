"""Benchmark of the service's live streams: the control loop's rate and the stream latency.

    .venv/bin/python bench/bench_service.py [--seconds 15] [--viewers 5] [--no-deflate]
                                            [--json out.json]

An ``octscan demo`` process (the real-time twin, camera 30 Hz JPEG 640 x 480, OCT 50 Hz, and the
service) runs the paper's circle scan after scan (``POST /api/path {"preset": "circle"}``, every
other one reversed to unwind alpha (:class:`ScanDriver`), start, wait), after a warm-up scan, for
``--seconds`` in each of three phases (the last scan of a phase runs to its end):

1. **baseline**: no viewer;
2. **one viewer**: the latency's reference;
3. **N viewers** (``--viewers``, 5): the claim.

A viewer holds three WebSockets, ``/ws/frames``, ``/ws/bscans`` and ``/ws/telemetry``, and does
what a browser does before drawing, short of decoding the JPEG (a browser decodes on its own
machine): it reads each message and its header. The viewers run in a **child process** (asyncio,
one task per socket) so that their CPU is their own, as a browser's is; on two cores they still
share the machine with the service and the twin, which is part of what is measured. Like a
browser, they offer permessage-deflate (``--no-deflate``: they do not).

**Loop rate**: one telemetry socket in this process, connected in every phase (it is part of the
baseline), reads the service's telemetry, one message per control step with ``time_s`` (the
loop's wall clock) and ``step``. Within each scan, from its first step on, each full second of
``time_s`` counts the steps whose stamp falls in it (by the ``step`` counter, so a message this
socket missed still counts); the seconds around a scan's start and end (path set, report written)
are not the loop at work and are left out. Polling ``GET /api/status``'s ``loop_hz`` would add
HTTP load and sample a moving window; its value in the telemetry is reported as a cross-check,
with the steps' compute time (``step_ms``) and the time from a scan's last step to the next one's
first (``between_scans``: the report, written on the loop's thread, and this bench's requests).
The twin's OCT rate over the same phase (B-scan seq over capture stamps, on a viewer's socket) is
reported beside it: the loop waits for each B-scan, so it cannot beat the OCT.

**Latency**: per frame and B-scan message, the wall time of receipt in the viewer minus the
header's ``stamp_ns`` (the twin's capture time, same machine, same clock); per viewer and
stream: median, p95, p99, the message rate and the seq gaps (messages the viewer never got); and
the telemetry messages per second while a scan steps (the loop publishes one per step).

**Targets** (the N-viewer phase): the median of the per-second loop counts >= 47.5 Hz and
>= 0.95 x the twin's measured OCT rate ("50 Hz within the resolution of a count per second on a
twin that itself runs at 49.x Hz on a busy machine"), and every viewer's p95 latency <= 100 ms on
``/ws/frames`` and on ``/ws/bscans``; and every scan (warm-up included) ``path done``, else the
load was not the paper's scan. Exit status 1 if a target is missed.

Reported as well: ratios against the baseline (loop) and the one-viewer phase (latency), the
CPU of the service (per thread: the main thread runs the event loop, hence every WebSocket
handler) and of the twin per phase, from ``/proc``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from octscan.client import ApiError, OctscanClient
from octscan.processes import free_loopback_port, stop_process

LOOP_MIN_HZ = 47.5
LOOP_MIN_OVER_OCT = 0.95
LATENCY_P95_MAX_MS = 100.0
SCAN_KEYS = ("state", "reason", "steps", "duration_s", "tracking_steps", "path_coverage")
SCAN_TIMEOUT_S = 120.0
"""A circle scan at the defaults (B-scans 0.1 mm apart: 190 points) takes about 45 s at 50 Hz;
one still running after this is stuck: aborted."""
EXTENSIONS = "Sec-WebSocket-Extensions"
SCAN_STATES = ("positioning", "tracking")
"""Telemetry modes of a scan's steps (``paused`` holds, ``idle`` waits: not counted)."""


def _free_port() -> int:
    """A free loopback port, never one given before in this run (two in a row may be equal)."""
    return free_loopback_port()


def _stats_ms(values_ms: list[float] | np.ndarray) -> dict[str, float]:
    v = np.asarray(values_ms, dtype=float)
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median_ms": round(float(np.median(v)), 2),
        "p95_ms": round(float(np.percentile(v, 95)), 2),
        "p99_ms": round(float(np.percentile(v, 99)), 2),
        "max_ms": round(float(v.max()), 2),
    }


# -- the viewers (child process) ------------------------------------------------------------------
async def _viewer_socket(
    url: str, kind: str, out: list, deflate: bool, ready: asyncio.Event, extensions: list
) -> None:
    from websockets.asyncio.client import connect

    from octscan.service.app import unpack

    async with connect(url, max_size=None, compression="deflate" if deflate else None,
                       additional_headers=_auth()) as ws:  # fmt: skip
        response = ws.response
        extensions.append(None if response is None else response.headers.get(EXTENSIONS))
        ready.set()
        while True:
            message = await ws.recv()
            t_ns = time.time_ns()
            if kind == "telemetry":
                out.append((t_ns, json.loads(message).get("time_s")))
            else:
                header, _jpeg = unpack(message)
                out.append((t_ns, header["stamp_ns"], header["seq"], len(message)))


async def _viewers_main(base_ws: str, n: int, deflate: bool) -> dict[str, Any]:
    kinds = ("frames", "bscans", "telemetry")
    records = [{k: [] for k in kinds} for _ in range(n)]
    extensions: list = []
    tasks, events = [], []
    for i in range(n):
        for kind in kinds:
            ev = asyncio.Event()
            events.append(ev)
            url = f"{base_ws}/ws/{kind}"
            coro = _viewer_socket(url, kind, records[i][kind], deflate, ev, extensions)
            tasks.append(asyncio.create_task(coro))
    await asyncio.wait_for(asyncio.gather(*(e.wait() for e in events)), 30.0)
    for r in records:  # what came in while the others connected is not the phase
        for v in r.values():
            v.clear()
    cpu0, t0 = _own_cpu_s(), time.monotonic()
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.readline)  # "stop", or the parent closed stdin
    cpu, wall = _own_cpu_s() - cpu0, time.monotonic() - t0
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    failed = [repr(t.exception()) for t in tasks if not t.cancelled() and t.exception()]
    return {
        "records": records,
        "cpu_fraction": cpu / wall,
        "wall_s": wall,
        "extensions": sorted({str(e) for e in extensions}),
        "failed": failed,
    }


def _own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def viewers_child(base_ws: str, n: int, deflate: bool) -> int:
    result = asyncio.run(_viewers_main(base_ws, n, deflate))
    print(json.dumps(result), flush=True)
    return 0


class Viewers:
    """N viewers in a child process: built once all sockets are open; ``stop`` returns the data."""

    def __init__(self, base_ws: str, n: int, deflate: bool) -> None:
        cmd = [sys.executable, __file__, "--viewers-child", base_ws, "--viewers", str(n)]
        if not deflate:
            cmd.append("--no-deflate")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self._readline(60.0)
        if line != "ready":
            self.close()
            raise RuntimeError(f"the viewers did not connect: {line!r}")

    def _readline(self, timeout_s: float) -> str:
        stdout = self.proc.stdout
        if stdout is None:
            return ""
        ready, _, _ = select.select([stdout], [], [], timeout_s)
        return stdout.readline().strip() if ready else ""

    def stop(self) -> dict[str, Any]:
        if self.proc.stdin is not None:
            self.proc.stdin.write("stop\n")
            self.proc.stdin.flush()
        line = self._readline(60.0)
        self.close()
        return dict(json.loads(line))

    def close(self) -> None:
        stop_process(self.proc)


# -- the loop meter (this process) ----------------------------------------------------------------
class TelemetryMeter:
    """One ``/ws/telemetry`` socket on its own thread: (time_s, scan_id, mode, step, loop_hz)."""

    def __init__(self, base_ws: str) -> None:
        self.samples: list[tuple[float, str | None, str, int | None, float, float | None]] = []
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._connected = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(base_ws,), daemon=True)
        self._thread.start()
        if not self._connected.wait(30.0):
            raise RuntimeError("the telemetry meter could not connect")

    def _run(self, base_ws: str) -> None:
        asyncio.set_event_loop(self._loop)
        self._task = self._loop.create_task(self._read(base_ws))
        try:
            self._loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass

    async def _read(self, base_ws: str) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed

        async with connect(f"{base_ws}/ws/telemetry", max_size=None,
                           additional_headers=_auth()) as ws:  # fmt: skip
            self._connected.set()
            with contextlib.suppress(ConnectionClosed):  # the service stopped
                await self._receive(ws)

    async def _receive(self, ws: Any) -> None:
        while True:
            m = json.loads(await ws.recv())
            loop_hz = float(m.get("loop_hz") or 0.0)
            row = (m["time_s"], m.get("scan_id"), str(m.get("mode")), m.get("step"), loop_hz,
                   m.get("step_ms"))  # fmt: skip
            with self._lock:
                self.samples.append(row)

    def take(self) -> list:
        with self._lock:
            return list(self.samples)

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(timeout=5.0)


def loop_rate(samples: list, scan_ids: set[str]) -> dict[str, Any]:
    """Per-second step counts within the phase's scans (see the module docstring)."""
    counts: list[int] = []
    reported, step_ms, gaps, idle_between = [], [], 0, []
    last_end: float | None = None
    for scan_id in sorted(scan_ids):
        rows = [r for r in samples if r[1] == scan_id and r[2] in SCAN_STATES and r[3] is not None]
        if len(rows) < 2:
            continue
        rows.sort(key=lambda r: r[0])
        t = np.array([r[0] for r in rows])
        step = np.array([r[3] for r in rows], dtype=int)
        gaps += int(np.sum(np.maximum(np.diff(step) - 1, 0)))
        edges = t[0] + np.arange(0.0, np.floor(t[-1] - t[0]) + 1.0)
        # s(x): the last step stamped before x; steps stamped in [a, b) = s(b) - s(a).
        s = step[np.searchsorted(t, edges, side="left") - 1]
        s[0] = step[0] - 1  # the scan's first step opens the first second
        counts += [int(c) for c in np.diff(s)]
        reported += [r[4] for r in rows]
        step_ms += [r[5] for r in rows if r[5] is not None]
        if last_end is not None:
            idle_between.append((t[0] - last_end) * 1e3)
        last_end = t[-1]
    if not counts:
        return {"seconds_counted": 0}
    c = np.array(counts, dtype=float)
    return {
        "seconds_counted": len(counts),
        "median_hz": float(np.median(c)),
        "p5_hz": float(np.percentile(c, 5)),
        "min_hz": float(c.min()),
        "mean_hz": round(float(c.mean()), 2),
        "service_loop_hz_median": float(np.median(reported)),
        "telemetry_steps_missed_by_meter": gaps,
        "step_compute": _stats_ms(step_ms),
        "between_scans": _stats_ms(idle_between),
    }


# -- CPU from /proc -------------------------------------------------------------------------------
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _stat(path: str) -> tuple[str, float] | None:
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    comm = text[text.index("(") + 1 : text.rindex(")")]
    fields = text[text.rindex(")") + 2 :].split()
    return comm, (int(fields[11]) + int(fields[12])) * _TICK_S  # utime + stime


def cpu_snapshot(pid: int) -> dict[str, Any]:
    """CPU seconds of the service (per thread) and of its children (the twin)."""
    threads = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        st = _stat(f"/proc/{pid}/task/{tid}/stat")
        if st is not None:
            name = "main (event loop)" if int(tid) == pid else st[0]
            threads[f"{tid}:{name}"] = st[1]
    children = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            kids = Path(f"/proc/{pid}/task/{tid}/children").read_text().split()
        except OSError:
            continue
        for kid in kids:
            st = _stat(f"/proc/{kid}/stat")
            if st is not None:
                children[kid] = st[1]
    return {"t": time.monotonic(), "threads": threads, "children": children}


def cpu_use(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Percent of one core between two snapshots."""
    dt = b["t"] - a["t"]
    per_thread = {k: 100 * (v - a["threads"].get(k, 0.0)) / dt for k, v in b["threads"].items()}
    top = sorted(per_thread.items(), key=lambda kv: -kv[1])[:6]
    twin = sum(v - a["children"].get(k, 0.0) for k, v in b["children"].items())
    return {
        "service_pct": round(sum(per_thread.values()), 1),
        "service_top_threads_pct": {k: round(v, 1) for k, v in top},
        "twin_pct": round(100 * twin / dt, 1),
        "load_avg_1min": os.getloadavg()[0],
    }


# -- streams --------------------------------------------------------------------------------------
def stream_summary(records: list, nominal_hz: float) -> dict[str, Any]:
    if len(records) < 3:
        return {"received": len(records)}
    r = np.array(records, dtype=np.int64)
    recv_ns, stamp_ns, seq = r[:, 0], r[:, 1], r[:, 2]
    return {
        "rate_hz": round((len(r) - 1) / ((recv_ns[-1] - recv_ns[0]) * 1e-9), 2),
        "source_rate_hz": round((seq[-1] - seq[0]) / ((stamp_ns[-1] - stamp_ns[0]) * 1e-9), 2),
        "nominal_hz": nominal_hz,
        "seq_gaps": int(np.sum(np.maximum(np.diff(seq) - 1, 0))),
        "latency": _stats_ms((recv_ns - stamp_ns) * 1e-6),
        "kbytes_per_message": round(float(np.mean(r[:, 3])) / 1e3, 1),
    }


def viewers_summary(data: dict[str, Any], scans_s: list[tuple[float, float]]) -> dict[str, Any]:
    """Per viewer and pooled; telemetry counted while a scan steps (``scans_s``: first, last)."""
    per_viewer = []
    scanning_s = sum(b - a for a, b in scans_s)
    for rec in data["records"]:
        stamps = np.array([m[1] for m in rec["telemetry"] if m[1] is not None], dtype=float)
        n = sum(int(np.sum((stamps >= a) & (stamps <= b))) for a, b in scans_s)
        per_viewer.append({
            "frames": stream_summary(rec["frames"], 30.0),
            "bscans": stream_summary(rec["bscans"], 50.0),
            "telemetry_hz_while_scanning": round(n / scanning_s, 2) if scanning_s else 0.0,
        })  # fmt: skip
    pooled = {}
    for kind in ("frames", "bscans"):
        lat = [
            (m[0] - m[1]) * 1e-6 for rec in data["records"] for m in rec[kind]
        ]  # every viewer's messages
        worst = max(v[kind].get("latency", {}).get("p95_ms", np.inf) for v in per_viewer)
        pooled[kind] = {"latency_all_viewers": _stats_ms(lat), "worst_viewer_p95_ms": worst}
    oct_hz = float(np.median([v["bscans"].get("source_rate_hz", 0.0) for v in per_viewer]))
    return {
        "viewers": len(per_viewer),
        "per_viewer": per_viewer,
        "pooled": pooled,
        "twin_oct_rate_hz": oct_hz,
        "viewer_process_cpu_pct": round(100 * data["cpu_fraction"], 1),
        "websocket_extensions": data["extensions"],
        "sockets_failed": data["failed"],
    }


# -- the bench ------------------------------------------------------------------------------------
class ScanDriver:
    """The paper's circle, scan after scan, one way round then the other.

    ``preset: circle`` is the circle of F_c0 seen from where the camera is now, and one scan
    winds alpha by about 2 pi (-3.14 -> 3.28 rad): a second one the same way round would need
    alpha past its limit (q_max 6.28 rad); the scan then leaves the tissue and the next one never
    reaches it. So every other scan takes the preset's points in reverse order (the same circle,
    unwinding alpha): every scan is the paper's, done in about 2170 steps (43.5 s). One that is not
    done after ``SCAN_TIMEOUT_S`` is aborted; a scan not ``path done`` fails the bench (the load
    was not the paper's scan).
    """

    def __init__(self, api: Any) -> None:
        self.api = api
        self.count = 0

    def scan(self) -> dict[str, Any]:
        api = self.api
        path = api.set_path(preset="circle")
        if self.count % 2:
            api.set_path(image_points=path["drawn_px"][::-1])
        self.count += 1
        scan_id = api.start()["id"]
        try:
            scan = api.wait(scan_id, timeout_s=SCAN_TIMEOUT_S, poll_s=0.1)
        except ApiError:  # still running: stuck, not the paper's scan
            api.abort()
            scan = api.wait(scan_id, timeout_s=SCAN_TIMEOUT_S, poll_s=0.1)
        metrics = api.metrics(scan["id"]) if scan["steps"] > 0 else {}
        return scan | {
            "duration_s": round((scan["ended_at_s"] or time.time()) - scan["started_at_s"], 2),
            **{k: metrics.get(k) for k in ("tracking_steps", "path_coverage")},
        }

    def run(self, seconds: float) -> list[dict[str, Any]]:
        """Scans back to back until ``seconds`` have passed (the last one runs to its end)."""
        deadline = time.monotonic() + seconds
        done = [self.scan()]
        while time.monotonic() < deadline:
            done.append(self.scan())
        return done


def phase(
    driver: ScanDriver, meter: TelemetryMeter, pid: int, seconds: float, viewers: Viewers | None
) -> dict[str, Any]:
    cpu0 = cpu_snapshot(pid)
    t0 = time.monotonic()
    scans = driver.run(seconds)
    elapsed = time.monotonic() - t0
    cpu1 = cpu_snapshot(pid)
    out: dict[str, Any] = {
        "duration_s": round(elapsed, 1),
        "scans": len(scans),
        "scan_list": [{k: s[k] for k in SCAN_KEYS} for s in scans],
        "loop": loop_rate(meter.take(), {s["id"] for s in scans}),
        "cpu": cpu_use(cpu0, cpu1),
    }
    if viewers is not None:
        samples = meter.take()
        scans_s = []
        for scan_id in {s["id"] for s in scans}:
            t = [r[0] for r in samples if r[1] == scan_id and r[2] in SCAN_STATES]
            if len(t) > 1:
                scans_s.append((min(t), max(t)))
        out["streams"] = viewers_summary(viewers.stop(), scans_s)
    return out


def _children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out += [int(k) for k in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
        except OSError:
            continue
    return out


def stop_demo(demo: subprocess.Popen) -> None:
    """SIGINT, then SIGTERM, then SIGKILL; then the twin, if the demo left it behind.

    SIGINT first: on SIGTERM, uvicorn (0.56) stops the server and then raises the signal again,
    whose default action ends the process before ``octscan demo``'s ``finally`` closes its
    runtime and its bridge-sim child: the twin would live on, orphaned, with its temp files.
    """
    if demo.poll() is not None:
        return
    kids = _children(demo.pid)
    for sig, wait_s in ((signal.SIGINT, 15.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        demo.send_signal(sig)
        try:
            demo.wait(timeout=wait_s)
            break
        except subprocess.TimeoutExpired:
            continue
    for kid in kids:  # still our twin (not a reused pid) and still running
        try:
            args = Path(f"/proc/{kid}/cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if "bridge-sim" in args:
            os.kill(kid, signal.SIGTERM)
            if "--config" in args:  # BridgeProcess's files, which the demo did not remove
                config = Path(args[args.index("--config") + 1])
                config.unlink(missing_ok=True)
                config.with_suffix(".log").unlink(missing_ok=True)


def _loop_ok(p: dict[str, Any], oct_hz: float) -> bool:
    median = p["loop"].get("median_hz", 0.0)
    return bool(median >= LOOP_MIN_HZ and median >= LOOP_MIN_OVER_OCT * oct_hz)


def _auth() -> dict[str, str]:
    """The bearer header for the demo's token (``OCTSCAN_TOKEN``, set by :func:`start_demo`)."""
    return {"Authorization": f"Bearer {os.environ.get('OCTSCAN_TOKEN', '')}"}


def start_demo(tmp: Path, port: int, *extra: str) -> tuple[subprocess.Popen, OctscanClient, Any]:
    """``octscan demo`` with its local user in ``tmp`` (its token there, not the real user's).

    Returns the process (its service seeing its twin), a client, and the log file; the token
    is put in ``OCTSCAN_TOKEN`` for this process and its children (the viewers).
    """
    log = (tmp / "demo.log").open("w")
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    demo = subprocess.Popen(
        [sys.executable, "-m", "octscan", "demo", "--port", str(port),
         "--set", f"service.recordings_dir={json.dumps(str(tmp / 'scans'))}", *extra],
        stdout=log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    token_file = tmp / "config" / "octscan" / "token"
    deadline = time.monotonic() + 60.0
    while not token_file.is_file() or not token_file.read_text().strip():
        if demo.poll() is not None or time.monotonic() > deadline:
            tail = (tmp / "demo.log").read_text()[-2000:]
            raise RuntimeError(f"the demo did not come up: {tail}")
        time.sleep(0.2)
    os.environ["OCTSCAN_TOKEN"] = token_file.read_text().strip()
    api = OctscanClient(f"http://127.0.0.1:{port}", timeout_s=10.0)
    while True:  # the service first listens, then sees the bridge
        try:
            api.wait_for_bridge(timeout_s=60.0)
            break
        except ApiError:
            if demo.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.3)
    return demo, api, log


def bench(seconds: float, n_viewers: int, deflate: bool) -> dict[str, Any]:
    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-service-"))
    demo, api, log = start_demo(tmp, port, "--set", "service.viser_port=0")
    base_ws = f"ws://127.0.0.1:{port}"
    meter: TelemetryMeter | None = None
    viewers: Viewers | None = None
    try:
        deadline = time.monotonic() + 60.0
        while True:  # the service first listens, then sees the bridge
            try:
                api.wait_for_bridge(timeout_s=60.0)
                break
            except ApiError as exc:
                if demo.poll() is not None or time.monotonic() > deadline:
                    log_tail = (tmp / "demo.log").read_text()[-2000:]
                    raise RuntimeError(f"the demo did not come up ({exc}): {log_tail}") from exc
                time.sleep(0.3)
        api.take_control()
        meter = TelemetryMeter(base_ws)
        driver = ScanDriver(api)
        warm_up = driver.scan()  # the first frame, numba's caches, the report's first figure
        phases: dict[str, Any] = {"baseline": phase(driver, meter, demo.pid, seconds, None)}
        for name, n in (("one_viewer", 1), (f"{n_viewers}_viewers", n_viewers)):
            viewers = Viewers(base_ws, n, deflate)
            phases[name] = phase(driver, meter, demo.pid, seconds, viewers)
            viewers = None
    finally:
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
        shutil.rmtree(tmp, ignore_errors=True)

    claim = phases[f"{n_viewers}_viewers"]
    one = phases["one_viewer"]
    base_loop = phases["baseline"]["loop"].get("median_hz", float("nan"))
    oct_hz = claim["streams"]["twin_oct_rate_hz"]
    ratios: dict[str, Any] = {
        f"loop_median_{name}_over_baseline": round(p["loop"].get("median_hz", 0.0) / base_loop, 3)
        for name, p in phases.items()
        if name != "baseline"
    }
    for kind in ("frames", "bscans"):
        a = claim["streams"]["pooled"][kind]["latency_all_viewers"]
        b = one["streams"]["pooled"][kind]["latency_all_viewers"]
        for q in ("median_ms", "p95_ms"):
            ratio = a.get(q, np.nan) / b.get(q, np.nan)
            ratios[f"{kind}_latency_{q[:-3]}_{n_viewers}_over_1"] = round(ratio, 2)
    scans = [warm_up, *(s for p in phases.values() for s in p["scan_list"])]
    checks = {
        "every_scan_done": all(s["reason"] == "path done" for s in scans),
        "loop_rate": _loop_ok(claim, oct_hz),
        "frames_latency_p95": claim["streams"]["pooled"]["frames"]["worst_viewer_p95_ms"]
        <= LATENCY_P95_MAX_MS,
        "bscans_latency_p95": claim["streams"]["pooled"]["bscans"]["worst_viewer_p95_ms"]
        <= LATENCY_P95_MAX_MS,
    }
    return {
        "seconds_per_phase": seconds,
        "cores": os.cpu_count(),
        "viewer_deflate_offered": deflate,
        "warm_up_scan": {k: warm_up[k] for k in SCAN_KEYS},
        "phases": phases,
        "ratios": ratios,
        "targets": {
            "loop_median_hz_min": LOOP_MIN_HZ,
            "loop_median_over_oct_min": LOOP_MIN_OVER_OCT,
            "latency_p95_ms_max_every_viewer": LATENCY_P95_MAX_MS,
        },
        "checks": checks,
        "baseline_loop_ok": _loop_ok(phases["baseline"], oct_hz),  # the N-viewer phase's OCT
        "pass": all(checks.values()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="of scans per phase")
    parser.add_argument("--viewers", type=int, default=5)
    parser.add_argument("--no-deflate", action="store_true", help="viewers refuse compression")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--viewers-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.viewers_child is not None:
        return viewers_child(args.viewers_child, args.viewers, not args.no_deflate)
    results = bench(args.seconds, args.viewers, not args.no_deflate)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0 if results["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
