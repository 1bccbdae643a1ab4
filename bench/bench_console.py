"""Benchmark of the console in a browser: the endoscope view's frame rate while the plots update.

    .venv/bin/python bench/bench_console.py [--seconds 20] [--width 1280 --height 800]
                                            [--json out.json] [--console-dir DIR]
                                            [--screenshots DIR]

An ``octscan demo`` (real-time twin: camera 30 Hz JPEG 640 x 480, OCT 50 Hz; the service; the
3D view) runs the paper's circle, scan after scan (bench_service's ScanDriver, through the API).
Debian's chromium (headless, no GPU: ``OCTSCAN_CHROMIUM``, default /usr/bin/chromium) opens the
console at the given size and watches; on two cores the browser, the service and the twin share
the machine, which is part of what is measured. Phases of ``--seconds`` each, in one command:

1. **camera** (the baseline): the rate at which the service receives the twin's frames
   (``/api/streams``, ``camera/frame``), sampled each second, no browser;
2. **console**: the console open, the 3D view hidden (what it does by itself on a machine
   without a GPU: docs/console.md);
3. **console + 3D**: the same with the viser view shown (WebGL in software here).

Per console phase, from the page's own counters (``window.octscan``): the frames the endoscope
view drew per second (each full second of the phase), the intervals between drawn frames
(median, p99), the camera frames it never drew (seq gaps), the B-scans drawn per second and the
telemetry messages per second that fed the plots (one per control step). The ratio of the view's
median rate to the camera's is the figure: 1.0 is every frame drawn.

Per console phase also the CPU each part of the system had, in cores (``cpu_cores``: the web
process, the controller, the twin, the twin's camera renderer, the workers, the browser; from
every thread's ``/proc/.../schedstat``), and the page's main thread's shares of the wall time
running and runnable but waiting for a core (``page_main_thread_running``,
``page_main_thread_waiting_for_a_core``): a page starved by the backend's real-time threads
waits most of the time.

Each per-second sample also notes the mode the page showed; ``scanning`` figures are the medians
over the seconds it showed positioning or tracking (the scans run back to back, with a moment
idle between two).

Targets (issue 17), with the 3D view hidden, while scanning: the endoscope view >= 25 fps, the
B-scans >= 20 drawn per second, the telemetry >= 40 messages/s; with the 3D view shown the figure
is reported, not a target (software WebGL takes the CPU the views would use: docs/console.md).
Exit status 1 if missed.

``--console-dir`` serves another build of the console (``service.console_dir``: a before/after
from the same conditions). ``--screenshots DIR`` writes the operate view mid-scan and the engineer
tab at the viewport's size as ``console_tracking_<W>x<H>.jpg`` and ``console_engineer_<W>x<H>.jpg``
(scripts/screenshots.sh runs it at both sizes for docs/console.md).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import ScanDriver, _free_port, start_demo, stop_demo  # noqa: E402
from octscan.client import ApiError, OctscanClient  # noqa: E402

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
TARGET_FPS = 25.0
TARGET_BSCAN_FPS = 20.0
TARGET_TELEMETRY_HZ = 40.0
SCANNING = ("positioning", "tracking")


def _pct(values: list[float], q: float) -> float | None:
    return None if not values else round(float(np.percentile(values, q)), 2)


class Scans:
    """ScanDriver in a thread: circles back to back until stopped."""

    def __init__(self, api: OctscanClient) -> None:
        self.driver = ScanDriver(api)
        self.done: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.done.append(self.driver.scan())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=60)


def _descendants(pid: int) -> list[int]:
    """``pid`` and every process below it (from /proc's parent links)."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parent[int(entry)] = int(stat[stat.rindex(")") + 2 :].split()[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += [c for c, pp in parent.items() if pp == p]
    return out


def _role(pid: int, roles: dict[int, str]) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
    for key, role in ((" demo ", "web"), (" controller ", "controller"), ("bridge-sim", "twin")):
        if key in cmd:
            return role
    if "resource_tracker" in cmd:
        return "other"
    if "multiprocessing" in cmd:  # a worker: the twin's camera renders, reports, path checks
        return {"twin": "twin_renderer", "controller": "controller_workers",
                "web": "web_workers"}.get(roles.get(ppid, ""), "other")  # fmt: skip
    if "--type=renderer" in cmd:
        return "browser_renderer"
    return "browser" if "chrom" in cmd else "other"


class ThreadTimes:
    """CPU time per role (the backend's processes, the browser's) over a phase, from each
    thread's ``/proc/PID/task/TID/schedstat`` (ns on a CPU, ns runnable but waiting for one).

    The figure that says whether the page is starved: its renderer's main thread's time waiting
    for a core beside its time running, as shares of the phase's wall time.
    """

    def __init__(self, demo_pid: int) -> None:
        self.demo_pid = demo_pid
        self._t0 = 0.0
        self._a: dict[tuple[int, int], tuple[int, int]] = {}

    def _snap(self) -> tuple[dict[tuple[int, int], tuple[int, int]], dict[int, str]]:
        roles: dict[int, str] = {}
        pids = _descendants(self.demo_pid) + [
            p for p in _descendants(os.getpid()) if p not in (os.getpid(), self.demo_pid)
        ]
        for p in pids:  # parents first: a worker's role is its parent's
            roles[p] = _role(p, roles)
        times: dict[tuple[int, int], tuple[int, int]] = {}
        for p in pids:
            try:
                tids = os.listdir(f"/proc/{p}/task")
            except OSError:
                continue
            for t in tids:
                try:
                    run, wait, _ = Path(f"/proc/{p}/task/{t}/schedstat").read_text().split()
                except (OSError, ValueError):
                    continue
                times[(p, int(t))] = (int(run), int(wait))
        return times, roles

    def start(self) -> None:
        self._a, _ = self._snap()
        self._t0 = time.monotonic()

    def stop(self) -> dict[str, Any]:
        b, roles = self._snap()
        wall_ns = (time.monotonic() - self._t0) * 1e9
        share: dict[str, float] = {}
        main: dict[int, tuple[float, float]] = {}
        for (p, t), (run, wait) in b.items():
            run0, wait0 = self._a.get((p, t), (0, 0))
            role = roles.get(p, "other")
            share[role] = share.get(role, 0.0) + (run - run0) / wall_ns
            if role == "browser_renderer" and p == t:
                main[p] = ((run - run0) / wall_ns, (wait - wait0) / wall_ns)
        out: dict[str, Any] = {
            "cpu_cores": {k: round(v, 3) for k, v in sorted(share.items())},
            "backend_cores": round(
                sum(v for k, v in share.items() if not k.startswith(("browser", "other"))), 3
            ),  # fmt: skip
        }
        if main:  # the page's renderer: the busiest one
            run, wait = max(main.values())
            out["page_main_thread_running"] = round(run, 3)
            out["page_main_thread_waiting_for_a_core"] = round(wait, 3)
        return out


def camera_phase(api: OctscanClient, seconds: float) -> dict[str, Any]:
    rates = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        time.sleep(1.0)
        rates.append(float(api.streams()["camera/frame"]["rate_hz"]))
    return {"camera_hz_median": round(statistics.median(rates), 2), "samples": len(rates)}


def _toggle_3d(page: Any, show: bool) -> None:
    """Show or hide the 3D view by the button's own handler: Playwright's click waits for two
    alike animation frames first, over 30 s with software WebGL drawing the 3D view."""
    if page.locator("#viewer").is_visible() != show:
        page.locator("#btn-3d").dispatch_event("click")


def console_phase(
    page: Any, seconds: float, show_3d: bool, demo_pid: int | None = None
) -> dict[str, Any]:
    _toggle_3d(page, show_3d)
    page.wait_for_timeout(2000)  # settle (viser's page loads)
    cpu = None if demo_pid is None else ThreadTimes(demo_pid)
    if cpu is not None:
        cpu.start()
    get = (
        "() => ({t: performance.now(), s: window.octscan.stats(),"
        " mode: document.querySelector('#mode').dataset.mode})"
    )
    start = page.evaluate(get)
    per_second: list[float] = []
    telemetry_hz: list[float] = []
    bscan_fps: list[float] = []
    modes: list[str] = []
    prev = start
    for _ in range(int(seconds)):
        page.wait_for_timeout(1000)
        now = page.evaluate(get)
        dt = (now["t"] - prev["t"]) / 1000
        per_second.append((now["s"]["frames"] - prev["s"]["frames"]) / dt)
        telemetry_hz.append((now["s"]["telemetry"] - prev["s"]["telemetry"]) / dt)
        bscan_fps.append(now["s"]["bscan_fps"])
        modes.append(now["mode"])
        prev = now
    use = {} if cpu is None else cpu.stop()
    times, seqs = page.evaluate(
        "() => [window.octscan.view.drawTimes, window.octscan.view.drawSeqs]"
    )
    t0 = start["t"]
    pairs = [(t, s) for t, s in zip(times, seqs, strict=True) if t >= t0]
    intervals = list(np.diff([t for t, _ in pairs])) if len(pairs) > 1 else []
    gaps = int(sum(max(0, b - a - 1) for (_, a), (_, b) in zip(pairs, pairs[1:], strict=False)))
    scanning = [i for i, m in enumerate(modes) if m in SCANNING]

    def med(values: list[float]) -> float | None:
        picked = [values[i] for i in scanning]
        return round(statistics.median(picked), 2) if picked else None

    return {
        "fps_median": round(statistics.median(per_second), 2),
        "fps_min": round(min(per_second), 2),
        "interval_ms_median": _pct(intervals, 50),
        "interval_ms_p99": _pct(intervals, 99),
        "frames_drawn": len(pairs),
        "camera_frames_not_drawn": gaps,
        "bscan_fps_median": round(statistics.median(bscan_fps), 2),
        "telemetry_hz_median": round(statistics.median(telemetry_hz), 2),
        "scanning_seconds": len(scanning),
        "scanning_fps_median": med(per_second),
        "scanning_bscan_fps_median": med(bscan_fps),
        "scanning_telemetry_hz_median": med(telemetry_hz),
        **use,
    }


def screenshots(page: Any, out_dir: Path, width: int, height: int) -> list[str]:
    """The operate view while a scan tracks, then the engineer tab (docs/console.md)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    _toggle_3d(page, False)
    page.wait_for_function(
        "() => document.querySelector('#mode').dataset.mode === 'tracking'"
        " && document.querySelector('[data-testid=along-path-canvas]').dataset.columns > 20",
        timeout=120000,
    )
    page.wait_for_timeout(1500)  # the plots and the B-scans catch up
    names = [f"console_tracking_{width}x{height}.jpg", f"console_engineer_{width}x{height}.jpg"]
    page.screenshot(path=str(out_dir / names[0]), type="jpeg", quality=85)
    page.click("#tab-engineer")
    page.wait_for_function(
        "() => document.querySelector(\"[data-testid='scan-list'] tbody tr\")"
        " && document.querySelector(\"[data-testid='event-log'] tbody tr\")",
        timeout=60000,
    )
    page.wait_for_timeout(1500)
    page.screenshot(path=str(out_dir / names[1]), type="jpeg", quality=85)
    page.click("#tab-operate")
    return names


def bench(
    seconds: float,
    width: int,
    height: int,
    console_dir: Path | None = None,
    shots: Path | None = None,
) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    port, viser = _free_port(), _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-console-"))
    extra = ["--set", f"service.viser_port={viser}"]
    if console_dir is not None:
        extra += ["--set", f"service.console_dir={json.dumps(str(console_dir.resolve()))}"]
    demo, api, log = start_demo(tmp, port, *extra)
    url = f"http://127.0.0.1:{port}"
    scans: Scans | None = None
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                api.wait_for_bridge(timeout_s=60.0)
                break
            except ApiError:
                if demo.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError((tmp / "demo.log").read_text()[-2000:]) from None
                time.sleep(0.3)
        api.take_control()
        scans = Scans(api)
        out: dict[str, Any] = {"viewport": f"{width}x{height}", "seconds": seconds}
        out["camera"] = camera_phase(api, seconds)
        chromium = os.environ.get("OCTSCAN_CHROMIUM", "/usr/bin/chromium")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(f"{url}/#token={os.environ['OCTSCAN_TOKEN']}")  # the demo's link
            page.wait_for_function("() => window.octscan && window.octscan.stats().frames > 3")
            if shots is not None:
                out["screenshots"] = screenshots(page, shots, width, height)
            out["console"] = console_phase(page, seconds, show_3d=False, demo_pid=demo.pid)
            out["console_3d"] = console_phase(page, seconds, show_3d=True, demo_pid=demo.pid)
            out["console_errors"] = errors
            browser.close()
        camera = out["camera"]["camera_hz_median"]
        for name in ("console", "console_3d"):
            out[name]["ratio_to_camera"] = round(out[name]["fps_median"] / camera, 3)
        scans.stop()
        out["scans"] = len(scans.done)
        out["scans_done"] = sum(1 for s in scans.done if s.get("reason") == "path done")
        return out
    finally:
        if scans is not None:
            scans.stop()
        stop_demo(demo)
        log.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=800)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--console-dir", type=Path, help="another build of the console to serve")
    ap.add_argument("--screenshots", type=Path, help="write screenshots here (docs/img)")
    args = ap.parse_args()
    result = bench(args.seconds, args.width, args.height, args.console_dir, args.screenshots)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    c = result["console"]
    fps, bscans, hz = (c["scanning_fps_median"], c["scanning_bscan_fps_median"],
                       c["scanning_telemetry_hz_median"])  # fmt: skip
    ok = fps is not None and bscans is not None and hz is not None
    ok = ok and fps >= TARGET_FPS and bscans >= TARGET_BSCAN_FPS and hz >= TARGET_TELEMETRY_HZ
    ok = ok and not result["console_errors"]
    print(f"target (3D hidden, scanning: endoscope >= {TARGET_FPS} fps, B-scans >= "
          f"{TARGET_BSCAN_FPS} fps, telemetry >= {TARGET_TELEMETRY_HZ} Hz, no console error): "
          f"{'met' if ok else 'MISSED'}", file=sys.stderr)  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
