"""Benchmark of the service with the console open: scans, the loop's timing and the E-stop.

    .venv/bin/python bench/bench_console_load.py [--scans 3] [--estop-trials 20] [--warmup 1]
                                                 [--max-minutes 40] [--json out.json]

One ``octscan demo`` (real-time twin, service, console; loopback only, free ports, its local
user and its recordings in a temporary folder) and, in one run, two phases on it:

1. **quiet**: no browser;
2. **console**: Debian's chromium (headless, no GPU: ``OCTSCAN_CHROMIUM``, default
   /usr/bin/chromium; Playwright) on the console at 1280 x 800, logged in by the demo's link
   (``/#token=...``, the demo's operator token: the same user that holds the lease here, so the
   console sends its enable signal, as the operator's console would), on the Operate tab (the
   default), once its endoscope view draws (``window.octscan.stats().frames > 3``). On two
   cores the browser, the service and the twin share the machine: that is the load measured.

Each phase, after ``--warmup`` scans not counted (quiet phase only: the first scans after the
start), runs ``--scans`` scripted scans through the REST API, all on the same path (the paper's
circle, ``preset: circle``, as the camera sees it, every other scan reversed: ``POST /api/path``,
``POST /api/scan/start``, ``GET /api/scans/{id}``
every 0.1 s until done/aborted/fault, ``GET /api/scans/{id}/metrics``; the control lease taken
once with ``POST /api/lease``), then ``--estop-trials`` E-stop trials: a scan on the same path,
``GET /api/scans/{id}`` until it is positioning or tracking, ``POST /api/estop``, and the time
from just before the POST until the API first says the scan's state is final is the figure:
the POST's own answer when it carries the scan in a final state (the controller answers once
it has ended the scan), checked by one ``GET /api/scans/{id}`` after it (not timed; a GET
that disagrees counts the trial as missed); else ``GET /api/scans/{id}`` every 5 ms until it
says so (the POST's own round trip is reported beside it); then
``POST /api/estop/reset`` (and ``POST /api/fault/ack`` if a fault is latched). The trials
alternate the priority of the bench's own thread that makes them: at **the web process's
real-time priority** (SCHED_FIFO ``WEB_FIFO_PRIORITY``, where allowed), the figure is the
service's time, as a client with a CPU of its own would see it; at **an ordinary priority**, it
adds the bench's own wait for a CPU beside the browser on the same two cores (measured: that
wait, not the service, made the tail: 0.15-0.24 s, where the service answered within 20 ms).
Both are reported; ``--estop-trials`` of each.

Figures per phase: scans done / total; bridge-loss events (``GET /api/events`` over the phase,
text starting ``bridge lost``; the watchdog's ``losses`` of ``GET /api/status`` as a cross-check);
the mean over the scans of ``image_err_px_mean`` and of ``path_coverage`` (metrics); the loop's
**step interval**: the service keeps no per-step wall stamp in ``timeline.csv`` (its
``step_ms`` is the step's compute time), so the interval is taken between the log times of
consecutive steps' ``/telemetry`` messages in the scan's MCAP recording (``time.time_ns()``
when the service records the step, right after it; read with
``octscan.controller.recording.read_recording`` after the phase, off the clock), p50 / p99 /
max; the **QP solve** time: ``solve_ms`` of ``timeline.csv`` (osqp's own solve time), p50 / p99;
``step_ms`` (the step's compute) as well; the controller's clock at its source, from the same
recordings' ``/oct/bscan`` messages: the intervals between the twin's stamps of consecutive
B-scans and each one's time from the twin's stamp to the controller's receipt (its log time;
one machine, one clock), p50 / p99; step figures pool the ``--scans`` scans (not the
E-stop trials'). The E-stop: p50 / p99 / max; a trial whose scan ends before it moves (a bridge
loss, a latched fault, a refused start) is no measurement: it is counted (``never_moving``) and
another is run, up to twice ``--estop-trials`` in all; fewer measured than asked fails the target.

Also reported: the console's own counters over the console phase (frames drawn and telemetry
messages per second, console errors), the service's other events, the faults acknowledged, and
the CPU per phase of this run (this process, the demo and the twin, chromium) against the rest
of the machine's (``/proc``) and the load average: other jobs on the machine are noise in every
figure, and a warning says when they took more than a quarter of a core.

Targets (exit status 1 if one is missed): with the console open every scan ends done with its
path done (one that stops progressing or spends its step budget ends ``stalled``), no
bridge-loss event, image error mean <= 1.5 x quiet + 0.5 px, step interval p99 <= 25 ms, QP
solve p99 <= 2 x quiet; the E-stop to a final state p99 <= 100 ms in both phases, from the
client at the real-time priority (the ordinary one's is reported, not a target). The bench
measures; a target missed is a finding, not a bench failure. Every wait has a timeout and the
whole run ``--max-minutes``; the demo and chromium are stopped on any exit.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from octscan.realtime import WEB_FIFO_PRIORITY

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_console import CHROMIUM_FLAGS  # noqa: E402
from bench_service import _free_port, stop_demo  # noqa: E402
from octscan.client import FINAL_STATES, ApiError, OctscanClient  # noqa: E402

VIEWPORT = (1280, 800)
SCAN_TIMEOUT_S = 180.0
"""A circle scan takes seconds, one that spends its step budget (3000) a minute or more on a
loaded machine; one still running after this is stuck: aborted."""
MOVING_STATES = ("positioning", "tracking")
ESTOP_POLL_S = 0.005
ESTOP_TIMEOUT_S = 5.0
MOVING_TIMEOUT_S = 30.0
FILES_TIMEOUT_S = 60.0
TELEMETRY_TOPIC = "/telemetry"
BSCAN_TOPIC = "/oct/bscan"

TARGET_ESTOP_P99_MS = 100.0
TARGET_STEP_P99_MS = 25.0
TARGET_IMAGE_ERR_FACTOR, TARGET_IMAGE_ERR_PLUS_PX = 1.5, 0.5
TARGET_SOLVE_FACTOR = 2.0


CLIENTS = ("realtime", "ordinary")
"""The priorities the E-stop trials' client thread takes in turn."""


def client_priority(which: str) -> bool:
    """Put the calling thread at ``which`` priority; False if the kernel refused (not root)."""
    try:
        if which == "realtime":
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                                  os.sched_param(WEB_FIFO_PRIORITY))  # fmt: skip
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True
    except (PermissionError, OSError, AttributeError):
        return False


class Timeout(Exception):
    """The whole run took longer than ``--max-minutes``."""


def _r(v: float | None, nd: int = 2) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


def _stats_ms(values_ms: list[float]) -> dict[str, Any]:
    v = np.asarray([x for x in values_ms if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"n": int(v.size), "p50_ms": _r(np.percentile(v, 50)),
            "p99_ms": _r(np.percentile(v, 99)), "max_ms": _r(v.max())}  # fmt: skip


def _mean(values: list[Any]) -> float | None:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return _r(sum(v) / len(v), 3) if v else None


# -- the machine ----------------------------------------------------------------------------------
def _busy_ticks() -> int:
    """Clock ticks the machine's CPUs were busy (/proc/stat: all but idle and iowait)."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    return sum(fields) - fields[3] - fields[4]


def _tree_ticks(pid: int) -> int:
    """CPU ticks of ``pid`` and its descendants (reaped ones in their parent's cutime)."""
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            stat = Path(f"/proc/{p}/stat").read_text()
            total += sum(int(x) for x in stat.rsplit(")", 1)[1].split()[11:15])
            for tid in os.listdir(f"/proc/{p}/task"):
                todo += [int(k) for k in Path(f"/proc/{p}/task/{tid}/children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total


class CpuMeter:
    """The CPU this run used (this process, the demo, chromium) and the rest of the machine's."""

    def __init__(self) -> None:
        self.t = time.monotonic()
        self.busy = _busy_ticks()
        self.ours = _tree_ticks(os.getpid())
        self.load = os.getloadavg()[0]

    def since(self, start: CpuMeter) -> dict[str, Any]:
        hz = os.sysconf("SC_CLK_TCK")
        dt = self.t - start.t
        ours = (self.ours - start.ours) / hz / dt
        others = max(0.0, (self.busy - start.busy) / hz / dt - ours)
        return {"cores_this_run": _r(ours), "cores_other_processes": _r(others),
                "load_1min_start": _r(start.load), "load_1min_end": _r(self.load)}  # fmt: skip


# -- the service ----------------------------------------------------------------------------------
class Service:
    """The bench's view of the demo: its client, its events, its recordings."""

    def __init__(self, api: OctscanClient, recordings: Path) -> None:
        self.api = api
        self.recordings = recordings
        self.acknowledged: list[str] = []
        self.scans_started = 0
        self._http = httpx.Client(base_url=api.base_url, timeout=10.0,
                                  headers={"authorization": f"Bearer {api.token}"})  # fmt: skip

    def events_since(self, n: int) -> list[dict[str, Any]]:
        """``GET /api/events?since=n`` (the client has no call for it)."""
        response = self._http.get("/api/events", params={"since": n})
        response.raise_for_status()
        return list(response.json())

    def close(self) -> None:
        self._http.close()

    def last_event(self) -> int:
        events = self.events_since(0)
        return int(events[-1]["n"]) if events else 0

    def ready(self) -> None:
        """No E-stop engaged, no fault latched, the bridge alive: a scan may start."""
        status = self.api.status()
        if status.get("estop_engaged"):
            self.api.estop_reset()
        if status.get("fault_latched"):
            self.acknowledged += self.api.acknowledge_faults().get("cleared", [])
        if not status["bridge"]["alive"]:
            self.api.wait_for_bridge(timeout_s=30.0)

    def start(self) -> str:
        self.ready()
        # The paper's circle as the current camera sees it (the same stretch of tissue whatever
        # the camera's position after the last scan), every other scan the other way round: a
        # circle turns the instrument's rotation by a full turn, and the next one the same way
        # runs into the rotation's limit (the robot has no way home yet). Pixels drawn again
        # after a scan would lie elsewhere on the tissue: the camera has moved.
        self.scans_started += 1
        path = self.api.set_path(preset="circle")
        if self.scans_started % 2 == 0:
            self.api.set_path(image_points=path["drawn_px"][::-1])
        return str(self.api.start()["id"])

    def wait_final(self, scan_id: str) -> dict[str, Any]:
        try:
            return self.api.wait(scan_id, timeout_s=SCAN_TIMEOUT_S, poll_s=0.1)
        except ApiError:  # still running: stuck
            self.api.abort()
            return self.api.wait(scan_id, timeout_s=SCAN_TIMEOUT_S, poll_s=0.1)

    def metrics(self, scan: dict[str, Any]) -> dict[str, Any]:
        if scan["steps"] == 0:
            return {}
        deadline = time.monotonic() + FILES_TIMEOUT_S
        while True:
            try:
                return self.api.metrics(scan["id"])
            except ApiError as exc:
                if exc.status_code != 409 or time.monotonic() > deadline:
                    return {}
                time.sleep(0.2)

    def scan(self) -> dict[str, Any]:
        scan = self.wait_final(self.start())
        metrics = self.metrics(scan)
        return {
            "id": scan["id"], "state": scan["state"], "reason": scan["reason"],
            "steps": scan["steps"],
            "duration_s": _r((scan["ended_at_s"] or time.time()) - scan["started_at_s"]),
            **{k: metrics.get(k) for k in ("image_err_px_mean", "path_coverage",
                                           "tracking_steps")},
        }  # fmt: skip

    def estop_trial(self) -> dict[str, Any]:
        scan_id = self.start()
        deadline = time.monotonic() + MOVING_TIMEOUT_S
        state = "starting"
        while state not in MOVING_STATES:
            state = self.api.scan(scan_id)["state"]
            if state in FINAL_STATES or time.monotonic() > deadline:
                if state not in FINAL_STATES:
                    self.api.abort()
                    self.wait_final(scan_id)
                self.ready()
                return {"id": scan_id, "never_moving": state}
            time.sleep(ESTOP_POLL_S)
        t0 = time.perf_counter()
        answer = self.api.estop("bench_console_load")
        post_ms = (time.perf_counter() - t0) * 1e3
        deadline = time.monotonic() + ESTOP_TIMEOUT_S
        said = answer.get("scan") if isinstance(answer, dict) else None
        disagreed = False
        if said is not None and said.get("id") == scan_id and said.get("state") in FINAL_STATES:
            summary = self.api.scan(scan_id)  # the API agrees (off the clock)
            final_ms = post_ms if summary["state"] == said["state"] else None
            disagreed = final_ms is None
            deadline = -1.0  # no polling
        while deadline >= 0:
            summary = self.api.scan(scan_id)
            if summary["state"] in FINAL_STATES:
                final_ms = (time.perf_counter() - t0) * 1e3
                break
            if time.monotonic() > deadline:
                final_ms = None
                break
            time.sleep(ESTOP_POLL_S)
        if final_ms is None:
            summary = self.wait_final(scan_id)
        out = {"id": scan_id, "from": state, "post_ms": _r(post_ms), "final_ms": _r(final_ms),
               "state": summary["state"], "reason": summary["reason"]}  # fmt: skip
        if disagreed:
            out["missed"] = "the E-stop's answer said final, GET /api/scans/{id} did not"
        elif final_ms is None:
            out["missed"] = f"not final {ESTOP_TIMEOUT_S} s after the E-stop"
        self._reset_after_estop()
        return out

    def _reset_after_estop(self) -> None:
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.api.estop_reset()
                break
            except ApiError:  # "still ending": the scan's end is not through yet
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        if self.api.status().get("fault_latched"):
            self.acknowledged += self.api.acknowledge_faults().get("cleared", [])
        time.sleep(0.3)  # as bench_estop: the twin takes the reset

    # -- after the phase, off the clock --------------------------------------------------------
    def files_of(self, scan_id: str) -> dict[str, list[float]]:
        """solve_ms, step_ms (timeline.csv) and the step intervals (scan.mcap's /telemetry)."""
        from octscan.controller.recording import read_recording

        directory = self.recordings / scan_id
        timeline, mcap = directory / "timeline.csv", directory / "scan.mcap"
        deadline = time.monotonic() + FILES_TIMEOUT_S
        while not timeline.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        out: dict[str, list[float]] = {
            "solve_ms": [],
            "step_ms": [],
            "interval_ms": [],
            "bscan_stamp_interval_ms": [],
            "bscan_latency_ms": [],
        }
        if timeline.is_file():
            with timeline.open(newline="") as f:
                for row in csv.DictReader(f):
                    for c in ("solve_ms", "step_ms"):
                        try:
                            out[c].append(float(row[c]))
                        except (KeyError, TypeError, ValueError):
                            pass
        if mcap.is_file():
            stamps: list[tuple[int, int]] = []
            bscans: list[tuple[int, int, int]] = []
            for m in read_recording(mcap):
                if m.topic == TELEMETRY_TOPIC:
                    stamps.append((int(m.json()["step"]), m.log_time_ns))
                elif m.topic == BSCAN_TOPIC:
                    bscans.append((m.sequence, m.publish_time_ns, m.log_time_ns))
            bscans.sort()
            for (q0, p0, _), (q1, p1, _) in zip(bscans, bscans[1:], strict=False):
                if q1 == q0 + 1:  # the twin's own clock: its stamps' intervals
                    out["bscan_stamp_interval_ms"].append((p1 - p0) / 1e6)
            # From the twin's stamp to the controller's receipt (one machine, one clock).
            out["bscan_latency_ms"] += [(t - p) / 1e6 for _, p, t in bscans]
            stamps.sort()
            for (s0, t0), (s1, t1) in zip(stamps, stamps[1:], strict=False):
                if s1 == s0 + 1:
                    out["interval_ms"].append((t1 - t0) / 1e6)
        return out


def phase(service: Service, name: str, scans: int, trials: int, warmup: int) -> dict[str, Any]:
    for i in range(warmup):
        w = service.scan()
        print(f"[{name}] warm-up scan {i + 1}/{warmup}: {w['state']} ({w['reason']})",
              file=sys.stderr, flush=True)  # fmt: skip
    n0 = service.last_event()
    losses0 = int(service.api.status()["bridge"].get("losses", 0))
    cpu0 = CpuMeter()
    t0 = time.time()
    done: list[dict[str, Any]] = []
    for i in range(scans):
        try:
            done.append(service.scan())
        except ApiError as exc:  # refused (a fault the acknowledgement did not clear, ...)
            done.append({"id": None, "state": "refused", "reason": exc.detail, "steps": 0,
                         "duration_s": None})  # fmt: skip
        s = done[-1]
        print(f"[{name}] scan {i + 1}/{scans}: {s['state']} ({s['reason']}), {s['steps']} steps, "
              f"{s['duration_s']} s", file=sys.stderr, flush=True)  # fmt: skip
    n1 = service.last_event()
    estops: list[dict[str, Any]] = []
    clients = [c for c in CLIENTS if client_priority(c)]
    client_priority("ordinary")
    measured = dict.fromkeys(clients, 0)
    # A scan that ends before it moves (a bridge loss, a fault) is no trial: another is run,
    # up to twice the trials in all; such scans are counted (never_moving).
    k = 0
    while min(measured.values()) < trials and len(estops) < 2 * trials * len(clients):
        client = clients[k % len(clients)]
        k += 1
        if measured[client] >= trials:
            continue
        client_priority(client)
        try:
            estops.append(service.estop_trial() | {"client": client})
        except ApiError as exc:
            estops.append({"never_moving": f"refused: {exc.detail}", "client": client})
            time.sleep(0.5)
        finally:
            client_priority("ordinary")
        e = estops[-1]
        if "never_moving" in e:
            print(f"[{name}] E-stop trial: the scan never moved ({e['never_moving']})",
                  file=sys.stderr, flush=True)  # fmt: skip
            continue
        measured[client] += 1
        missed = f", {e['missed']}" if "missed" in e else ""
        print(f"[{name}] E-stop {measured[client]}/{trials} ({client} client): "
              f"{e.get('final_ms')} ms ({e.get('state')}{missed})",
              file=sys.stderr, flush=True)  # fmt: skip
    t1 = time.time()
    cpu = CpuMeter().since(cpu0)
    events = service.events_since(n0)
    losses1 = int(service.api.status()["bridge"].get("losses", 0))

    def lost(evs: list[dict[str, Any]]) -> int:
        return sum(1 for e in evs if str(e.get("text", "")).startswith("bridge lost"))

    return {
        "scans": done,
        "estop_trials_wanted": trials,
        "estop_trials": estops,
        "estop_clients": clients,
        "events": [e for e in events if e.get("kind") != "scan"],
        "bridge_lost_scans": lost([e for e in events if e["n"] <= n1]),
        "bridge_lost_estop": lost([e for e in events if e["n"] > n1]),
        "watchdog_losses": losses1 - losses0,
        "wall_s": _r(t1 - t0, 1),
        "cpu": cpu,
    }


def summarise(service: Service, p: dict[str, Any]) -> dict[str, Any]:
    pooled: dict[str, list[float]] = {
        "solve_ms": [],
        "step_ms": [],
        "interval_ms": [],
        "bscan_stamp_interval_ms": [],
        "bscan_latency_ms": [],
    }
    for s in p["scans"]:
        if s["id"] is None:
            continue
        for k, v in service.files_of(s["id"]).items():
            pooled[k] += v

    def estop_of(client: str) -> dict[str, Any]:
        trials = [e for e in p["estop_trials"] if e.get("client", "ordinary") == client]
        out = _stats_ms([e["final_ms"] for e in trials if e.get("final_ms") is not None])
        out["wanted"] = p["estop_trials_wanted"] if client in p["estop_clients"] else 0
        out["missed"] = sum(1 for e in trials if "missed" in e)
        out["never_moving"] = sum(1 for e in trials if "never_moving" in e)
        out["post_ms"] = _stats_ms([e["post_ms"] for e in trials if "post_ms" in e])
        return out

    interval = _stats_ms(pooled["interval_ms"])
    interval["over_25ms"] = int(sum(1 for x in pooled["interval_ms"] if x > 25.0))
    return {
        "scans_done": sum(
            1 for s in p["scans"] if s["state"] == "done" and s["reason"] == "path done"
        ),  # fmt: skip
        "scans_state_done": sum(1 for s in p["scans"] if s["state"] == "done"),
        "scans_total": len(p["scans"]),
        "bridge_lost_events": p["bridge_lost_scans"] + p["bridge_lost_estop"],
        "image_err_px_mean": _mean([s.get("image_err_px_mean") for s in p["scans"]]),
        "path_coverage_mean": _mean([s.get("path_coverage") for s in p["scans"]]),
        "step_interval": interval,
        "qp_solve": _stats_ms(pooled["solve_ms"]),
        "step_compute": _stats_ms(pooled["step_ms"]),
        "bscan_stamp_interval": _stats_ms(pooled["bscan_stamp_interval_ms"]),
        "bscan_latency": _stats_ms(pooled["bscan_latency_ms"]),
        "estop_to_final": estop_of("ordinary"),
        "estop_to_final_rt_client": estop_of("realtime"),
        "wall_s": p["wall_s"],
        "cpu": p["cpu"],
    }


# -- the console ----------------------------------------------------------------------------------
TIMER_JS = """(() => { window.__late = []; let last = performance.now();
  setInterval(() => { const now = performance.now(); window.__late.push(now - last - 100);
                      last = now; }, 100); })();"""
"""A 100 ms timer on the page's main thread, its lateness kept: how far behind the page runs
(its clicks, its drawing, its dead-man's "alive" wait as long)."""

NO_WINDOW_JS = """(() => { const W = window.WebSocket;
  window.WebSocket = function (url, protocols) {
    return new W(String(url).replace(/([?&])window=\\d+&?/, "$1").replace(/[?&]$/, ""), protocols);
  };
  window.WebSocket.prototype = W.prototype;
  Object.assign(window.WebSocket, { CONNECTING: 0, OPEN: 1, CLOSING: 2, CLOSED: 3 }); })();"""
"""``--no-window``: the console's sockets without their flow control (``?window=``), as the
console was before it (the baseline of the page's figures)."""


class EnableSampler:
    """``GET /api/lease`` every 50 ms in a thread of its own: the dead-man enable's age."""

    def __init__(self, url: str, token: str) -> None:
        import threading

        self.ages_s: list[float] = []
        self._stop = threading.Event()
        self._api = OctscanClient(url, timeout_s=10.0, token=token)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            try:
                age = self._api._call("GET", "/api/lease").get("enable_age_s")
            except ApiError:
                continue
            if age is not None:
                self.ages_s.append(float(age))

    def close(self) -> list[float]:
        self._stop.set()
        self._thread.join(timeout=5)
        self._api.close()
        return self.ages_s


class Console:
    """Chromium on the console, Operate tab, frames flowing; closed by :meth:`close`."""

    def __init__(self, url: str, token: str, window: bool = True) -> None:
        from playwright.sync_api import sync_playwright

        self.errors: list[str] = []
        self._pw = sync_playwright().start()
        self.browser = None
        try:
            chromium = os.environ.get("OCTSCAN_CHROMIUM", "/usr/bin/chromium")
            self.browser = self._pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS,
                                                    timeout=60000)  # fmt: skip
            context = self.browser.new_context(viewport={"width": VIEWPORT[0],
                                                         "height": VIEWPORT[1]})  # fmt: skip
            if not window:
                context.add_init_script(NO_WINDOW_JS)
            context.add_init_script(TIMER_JS)
            self.page = context.new_page()
            self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error"
                         else None)  # fmt: skip
            self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
            self.page.goto(f"{url}/#token={token}", timeout=30000)
            self.page.wait_for_function("() => window.octscan && window.octscan.stats().frames > 3",
                                        timeout=30000)  # fmt: skip
            selected = self.page.get_attribute("#tab-operate", "aria-selected", timeout=5000)
            if selected != "true" or not self.page.locator("#operate").is_visible():
                raise RuntimeError("the console did not open on its Operate tab")
        except BaseException:
            self.close()
            raise

    def stats(self) -> dict[str, Any]:
        return dict(self.page.evaluate("() => window.octscan.stats()"))

    def timer_late_ms(self) -> list[float]:
        """How late each 100 ms timer of the page's main thread fired since the last call."""
        return [float(x) for x in self.page.evaluate("() => window.__late.splice(0)")]

    def close(self) -> None:
        try:
            if self.browser is not None:
                self.browser.close()
        finally:
            self.browser = None
            self._pw.stop()


# -- the run --------------------------------------------------------------------------------------
def start_demo(tmp: Path, port: int, *extra: str) -> tuple[subprocess.Popen, Any]:
    """bench_service's ``start_demo``, started only: the caller holds the process at once.

    (bench_service's waits for the twin before it returns the process: a demo that never sees
    its twin would be left running.) Its local user and recordings are in ``tmp``.
    """
    log = (tmp / "demo.log").open("w")
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    demo = subprocess.Popen(
        [sys.executable, "-m", "octscan", "demo", "--port", str(port),
         "--set", f"service.recordings_dir={json.dumps(str(tmp / 'scans'))}", *extra],
        stdout=log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    return demo, log


def connect(tmp: Path, port: int, demo: subprocess.Popen) -> OctscanClient:
    """The demo's operator token (the file it writes, as it prints it) and a client on it."""
    token_file = tmp / "config" / "octscan" / "token"
    deadline = time.monotonic() + 60.0
    while not token_file.is_file() or not token_file.read_text().strip():
        if demo.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(
                f"the demo did not come up: {(tmp / 'demo.log').read_text()[-2000:]}"
            )
        time.sleep(0.2)
    api = OctscanClient(f"http://127.0.0.1:{port}", timeout_s=10.0,
                        token=token_file.read_text().strip())  # fmt: skip
    while True:  # the service first listens, then sees the bridge
        try:
            api.wait_for_bridge(timeout_s=60.0)
            return api
        except ApiError:
            if demo.poll() is not None or time.monotonic() > deadline:
                api.close()
                raise
            time.sleep(0.3)


def bench(scans: int, trials: int, warmup: int, window: bool = True) -> dict[str, Any]:
    port, viser = _free_port(), _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-console-load-"))
    demo = log = api = console = service = None
    try:
        demo, log = start_demo(tmp, port, "--set", f"service.viser_port={viser}")
        api = connect(tmp, port, demo)
        service = Service(api, tmp / "scans")
        api.take_control()
        out: dict[str, Any] = {"scans": scans, "estop_trials": trials, "warmup": warmup,
                               "path": "preset circle", "viewport": f"{VIEWPORT[0]}x{VIEWPORT[1]}",
                               "cpus": os.cpu_count()}  # fmt: skip
        raw = {"quiet": phase(service, "quiet", scans, trials, warmup)}
        console = Console(f"http://127.0.0.1:{port}", api.token or "", window)
        before = console.stats()
        console.timer_late_ms()
        sampler = EnableSampler(f"http://127.0.0.1:{port}", api.token or "")
        t0 = time.monotonic()
        raw["console"] = phase(service, "console", scans, trials, 0)
        after = console.stats()
        dt = time.monotonic() - t0
        ages = sampler.close()
        late = console.timer_late_ms()
        timeout_s = float(api._call("GET", "/api/lease")["enable_timeout_s"])
        out["browser"] = {
            "flow_control": window,
            "frames_drawn_per_s": _r((after["frames"] - before["frames"]) / dt),
            "telemetry_per_s": _r((after["telemetry"] - before["telemetry"]) / dt),
            "timer_late": _stats_ms(late),
            "enable_age": _stats_ms([1000 * a for a in ages]),
            "enable_samples_over_timeout": sum(1 for a in ages if a > timeout_s),
            "enable_timeout_s": timeout_s,
            "errors": console.errors,
        }  # fmt: skip
        console.close()
        console = None
        for name, p in raw.items():
            out[name] = summarise(service, p)
        out["raw"] = raw
        out["faults_acknowledged"] = service.acknowledged
        return out
    finally:
        signal.alarm(0)  # the clean-up is not cut short
        if console is not None:
            console.close()
        if service is not None:
            service.close()
        if api is not None:
            api.close()
        if demo is not None:
            stop_demo(demo)
        if log is not None:
            log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def targets(r: dict[str, Any]) -> list[tuple[str, bool]]:
    q, c = r["quiet"], r["console"]

    def le(a: float | None, b: float | None) -> bool:
        return a is not None and b is not None and a <= b

    qi = q["image_err_px_mean"]
    img_max = None if qi is None else TARGET_IMAGE_ERR_FACTOR * qi + TARGET_IMAGE_ERR_PLUS_PX
    qs = q["qp_solve"]["p99_ms"]
    solve_max = None if qs is None else TARGET_SOLVE_FACTOR * qs
    out = [
        ("console: every scan done (path done)",
         c["scans_total"] > 0 and c["scans_done"] == c["scans_total"]),
        ("console: 0 bridge-loss events", c["bridge_lost_events"] == 0),
        (f"console: image error mean <= {TARGET_IMAGE_ERR_FACTOR} x quiet + "
         f"{TARGET_IMAGE_ERR_PLUS_PX} px ({_r(img_max)})", le(c["image_err_px_mean"], img_max)),
        (f"console: step interval p99 <= {TARGET_STEP_P99_MS} ms",
         le(c["step_interval"]["p99_ms"], TARGET_STEP_P99_MS)),
        (f"console: QP solve p99 <= {TARGET_SOLVE_FACTOR} x quiet ({_r(solve_max)} ms)",
         le(c["qp_solve"]["p99_ms"], solve_max)),
    ]  # fmt: skip
    for name in ("quiet", "console"):
        e = r[name]["estop_to_final_rt_client"]
        complete = e["n"] == e["wanted"] > 0 and e["missed"] == 0
        out.append((f"{name}: E-stop to final p99 <= {TARGET_ESTOP_P99_MS} ms, client at "
                    f"real-time {WEB_FIFO_PRIORITY} ({e['n']} of {e['wanted']} trials measured)",
                    complete and le(e["p99_ms"], TARGET_ESTOP_P99_MS)))  # fmt: skip
    return out


def table(r: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return "-" if v is None else str(v)

    rows = [("figure", "quiet", "console")]
    for label, get in (
        ("scans path done / total", lambda p: f"{p['scans_done']} / {p['scans_total']}"),
        ("scans in state done (any reason)", lambda p: f(p["scans_state_done"])),
        ("bridge-loss events", lambda p: f(p["bridge_lost_events"])),
        ("image error mean [px]", lambda p: f(p["image_err_px_mean"])),
        ("path coverage (mean)", lambda p: f(p["path_coverage_mean"])),
        ("step interval p50 / p99 / max [ms]", lambda p: "{} / {} / {}".format(
            *(f(p["step_interval"][k]) for k in ("p50_ms", "p99_ms", "max_ms")))),
        ("steps over 25 ms / intervals", lambda p: f"{p['step_interval'].get('over_25ms', 0)} / "
                                                   f"{p['step_interval']['n']}"),
        ("QP solve p50 / p99 [ms]", lambda p: f"{f(p['qp_solve']['p50_ms'])} / "
                                              f"{f(p['qp_solve']['p99_ms'])}"),
        ("step compute p50 / p99 [ms]", lambda p: f"{f(p['step_compute']['p50_ms'])} / "
                                                  f"{f(p['step_compute']['p99_ms'])}"),
        ("B-scan interval by the twin's stamps p50 / p99 [ms]", lambda p: "{} / {}".format(
            *(f(p["bscan_stamp_interval"].get(k)) for k in ("p50_ms", "p99_ms")))),
        ("B-scan stamp to the controller p50 / p99 [ms]", lambda p: "{} / {}".format(
            *(f(p["bscan_latency"].get(k)) for k in ("p50_ms", "p99_ms")))),
        ("E-stop to final, real-time client p50 / p99 / max [ms]", lambda p: "{} / {} / {}"
         .format(*(f(p["estop_to_final_rt_client"][k]) for k in ("p50_ms", "p99_ms", "max_ms")))),
        ("E-stop to final, ordinary client p50 / p99 / max [ms]", lambda p: "{} / {} / {}"
         .format(*(f(p["estop_to_final"][k]) for k in ("p50_ms", "p99_ms", "max_ms")))),
        ("E-stop trials measured / wanted (each client)", lambda p: "{} + {} / {}".format(
            p["estop_to_final_rt_client"]["n"], p["estop_to_final"]["n"],
            p["estop_to_final"]["wanted"])),
        ("E-stop: not final in 5 s / never moved", lambda p: "{} / {}".format(
            p["estop_to_final"]["missed"], p["estop_to_final"]["never_moving"])),
        ("E-stop POST p50 / p99 [ms]", lambda p: "{} / {}".format(
            *(f(p["estop_to_final"]["post_ms"][k]) for k in ("p50_ms", "p99_ms")))),
        ("phase wall time [s]", lambda p: f(p["wall_s"])),
        ("CPU cores: this run / other processes", lambda p: "{} / {}".format(
            f(p["cpu"]["cores_this_run"]), f(p["cpu"]["cores_other_processes"]))),
        ("load 1-min: start / end", lambda p: "{} / {}".format(
            f(p["cpu"]["load_1min_start"]), f(p["cpu"]["load_1min_end"]))),
    ):  # fmt: skip
        rows.append((label, get(r["quiet"]), get(r["console"])))
    w = [max(len(row[i]) for row in rows) for i in range(3)]
    lines = [f"{a:<{w[0]}}  {b:>{w[1]}}  {c:>{w[2]}}" for a, b, c in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _on_alarm(_signum: int, _frame: Any) -> None:
    raise Timeout("the run took longer than --max-minutes")


def _on_term(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)  # unwinds: the finally blocks stop chromium and the demo


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=3)
    ap.add_argument("--estop-trials", type=int, default=20)
    ap.add_argument(
        "--warmup", type=int, default=1, help="scans not counted before the quiet phase"
    )
    ap.add_argument("--max-minutes", type=float, default=40.0)
    ap.add_argument(
        "--no-window",
        action="store_true",
        help="the console's sockets without flow control (?window=): the baseline",
    )
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.signal(signal.SIGTERM, _on_term)
    signal.signal(signal.SIGHUP, _on_term)
    signal.alarm(max(1, int(args.max_minutes * 60)))
    try:
        result = bench(args.scans, args.estop_trials, args.warmup, window=not args.no_window)
    finally:
        signal.alarm(0)
    checks = targets(result)
    result["targets"] = {name: ok for name, ok in checks}
    print(table(result))
    b = result["browser"]
    print(f"\nbrowser: {b['frames_drawn_per_s']} frames drawn/s, {b['telemetry_per_s']} telemetry "
          f"messages/s, {len(b['errors'])} console errors")  # fmt: skip
    late, age = b["timer_late"], b["enable_age"]
    print(f"page (flow control {'on' if b['flow_control'] else 'off'}): its 100 ms timer late "
          f"p50 {late['p50_ms']} / p99 {late['p99_ms']} / max {late['max_ms']} ms; dead-man "
          f"enable age p50 {age['p50_ms']} / p99 {age['p99_ms']} / max {age['max_ms']} ms, "
          f"{b['enable_samples_over_timeout']} of {age['n']} samples over its "
          f"{b['enable_timeout_s']:g} s timeout")  # fmt: skip
    if result["faults_acknowledged"]:
        print(f"faults acknowledged: {result['faults_acknowledged']}")
    for name in ("quiet", "console"):
        events = Counter(re.sub(r"\d+", "#", str(e["text"])) for e in result["raw"][name]["events"]
                         if e.get("kind") != "estop")  # fmt: skip
        if events:
            print(f"{name} events (not scan, not E-stop; count x text):")
            for text, count in events.most_common():
                print(f"  {count:4d} x {text}")
    for name in ("quiet", "console"):
        others = result[name]["cpu"]["cores_other_processes"]
        if others is not None and others > 0.25:
            print(
                f"WARNING: {name}: other processes used {others} of the machine's "
                f"{os.cpu_count()} cores during the phase: its figures are not this run's alone"
            )
    print()
    for name, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
