"""Benchmark: a path near an image corner checked while a scan runs, and the scan's loop meanwhile.

    .venv/bin/python bench/bench_path_check_load.py [--scans 3] [--checks 4] [--json out.json]

One ``octscan demo`` (three processes: twin, controller, web; loopback, free ports, its local
user and recordings in a temporary folder). Each of ``--scans`` circle scans (the paper's
circle, every other one reversed, as bench_console_load runs them) is started through the API,
and while it runs ``--checks`` path checks of a path near the image's top-left corner are
posted back to back (``POST /api/path/check`` with a body: the check of a path that is not set;
the scan's path is not touched). Figures: each check's answer time (from before the POST to the
answer) and how many of its points came back "not checked" (the budget
``service.path_check_budget_s`` spent); the scan's step intervals from its recording (the log
times of consecutive steps' ``/telemetry``, as bench_console_load reads them), split into the
steps while a check was in flight and the others. A baseline scan with no check runs first.

Targets (exit 1 if missed): every check answers within 2 s; the step interval p99 while checks
run <= 25 ms (period 20 ms).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_console_load import (  # noqa: E402
    Service,
    _free_port,
    _stats_ms,
    connect,
    start_demo,
)
from octscan.processes import stop_process  # noqa: E402

CORNER_PATH = [[12.0, 14.0], [70.0, 18.0], [120.0, 40.0], [60.0, 90.0], [20.0, 120.0]]
"""A stroke near the top-left corner of the 640 x 480 frame (slow to check: the camera must
travel to its limits to see it)."""

CHECK_ANSWER_S = 2.0
STEP_P99_MS = 25.0


def _in_flight(t_ns: int, windows: list[tuple[int, int]]) -> bool:
    return any(a <= t_ns <= b for a, b in windows)


def one_scan(service: Service, checks: int) -> dict[str, Any]:
    """A scan; ``checks`` corner checks posted while it runs; its figures."""
    from octscan.controller.recording import read_recording

    api = service.api
    scan_id = service.start()
    windows: list[tuple[int, int]] = []
    answers: list[dict[str, Any]] = []

    def check_loop() -> None:
        while api.scan(scan_id)["state"] not in ("positioning", "tracking"):
            time.sleep(0.05)
        for _ in range(checks):
            if api.scan(scan_id)["state"] in ("done", "aborted", "fault", "stalled"):
                break
            t0_ns, t0 = time.time_ns(), time.perf_counter()
            r = service._http.post("/api/path/check", json={"image_points": CORNER_PATH},
                                   timeout=30.0)  # fmt: skip
            dt_ms = (time.perf_counter() - t0) * 1e3
            windows.append((t0_ns, time.time_ns()))
            body = r.json() if r.status_code == 200 else {}
            unchecked = sum(1 for s in body.get("stretches", [])
                            if "not checked" in str(s.get("reason", "")))  # fmt: skip
            answers.append({"status": r.status_code, "answer_ms": round(dt_ms, 1),
                            "stretches": len(body.get("stretches", [])),
                            "not_checked_stretches": unchecked})  # fmt: skip

    thread = threading.Thread(target=check_loop, daemon=True)
    if checks:
        thread.start()
    final = service.wait_final(scan_id)
    if checks:
        thread.join(timeout=60)
    # The step intervals with their log time, from the recording (off the clock).
    directory = service.recordings / scan_id
    deadline = time.monotonic() + 60
    while not (directory / "timeline.csv").is_file() and time.monotonic() < deadline:
        time.sleep(0.2)
    stamps = sorted((int(m.json()["step"]), m.log_time_ns)
                    for m in read_recording(directory / "scan.mcap")
                    if m.topic == "/telemetry")  # fmt: skip
    during, other = [], []
    for (s0, t0), (s1, t1) in zip(stamps, stamps[1:], strict=False):
        if s1 == s0 + 1:
            (during if _in_flight(t1, windows) else other).append((t1 - t0) / 1e6)
    return {"id": scan_id, "state": final["state"], "reason": final["reason"],
            "steps": final["steps"], "checks": answers,
            "interval_during_checks": _stats_ms(during),
            "interval_other": _stats_ms(other)}  # fmt: skip


def bench(scans: int, checks: int) -> dict[str, Any]:
    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-path-check-"))
    demo = log = api = service = None
    try:
        demo, log = start_demo(tmp, port, "--set", "service.viser_port=0")
        api = connect(tmp, port, demo)
        service = Service(api, tmp / "scans")
        api.take_control()
        baseline = one_scan(service, 0)
        runs = [one_scan(service, checks) for _ in range(scans)]
    finally:
        if service is not None:
            service.close()
        if api is not None:
            api.close()
        if demo is not None:
            stop_process(demo)
        if log is not None:
            log.close()
        shutil.rmtree(tmp, ignore_errors=True)
    answers = [a["answer_ms"] for r in runs for a in r["checks"]]
    during = [r["interval_during_checks"] for r in runs]
    worst_p99 = max((d["p99_ms"] for d in during if d.get("p99_ms") is not None), default=None)
    return {
        "baseline": baseline,
        "scans": runs,
        "check_answer": _stats_ms(answers),
        "checks_not_ok": sum(1 for r in runs for a in r["checks"] if a["status"] != 200),
        "interval_during_checks_worst_p99_ms": worst_p99,
        "targets": {
            "checks_within_2s": bool(answers) and max(answers) <= CHECK_ANSWER_S * 1e3,
            "step_p99_during_checks_le_25ms": worst_p99 is not None and worst_p99 <= STEP_P99_MS,
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=3)
    ap.add_argument("--checks", type=int, default=4)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    out = bench(args.scans, args.checks)
    print(f"check answer p50 / p99 / max: {out['check_answer']}")
    print(f"baseline scan step interval: {out['baseline']['interval_other']}")
    for r in out["scans"]:
        print(
            f"scan {r['id']}: {r['state']} ({r['reason']}), {r['steps']} steps; during checks "
            f"{r['interval_during_checks']}; other {r['interval_other']}; checks "
            f"{[(a['answer_ms'], a['not_checked_stretches']) for a in r['checks']]}"
        )
    for name, ok in out["targets"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0 if all(out["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
