"""Benchmark of the twin's B-scan clock: how regular the controller's clock is at its source.

    .venv/bin/python bench/bench_twin_clock.py [--rest-s 10] [--scans 2] [--json out.json]
                                               [--set KEY=VALUE ...]

The controller steps once per B-scan (the OCT, ``twin.oct_rate_hz`` = 50 Hz, is the control
clock): its step interval can be no more regular than the B-scans' arrival. One ``octscan
demo`` (twin, controller, web process; no browser); this process subscribes, on a zenoh
session of its own at the twin's endpoint, to the B-scans and records for each its arrival
time and its stamp (the twin's clock when it took it). First ``--rest-s`` seconds with the
robot at rest (the twin's sensor cache reuses its renders), then ``--scans`` circle scans
through the REST API, the robot moving (bench_service's ``ScanDriver``: ``preset: circle``,
every other one reversed).

Per phase: the intervals between consecutive B-scans by arrival and by stamp, p50 / p99 /
max, and how many arrival intervals exceed 25 ms (the controller's step-interval target in
bench_console_load), and the twin's own rates (its status: joint loop, camera, OCT) at the
end of each phase. ``--set`` passes settings to the demo (repeatable). The arrival includes this
process's own scheduling, as the controller's does; the stamp is the twin's OCT thread's own
timing. No target: a figure to read beside bench_console_load's step intervals.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import ScanDriver, _free_port, start_demo, stop_demo  # noqa: E402
from octscan.bridge import keys  # noqa: E402
from octscan.bridge import messages as msg  # noqa: E402
from octscan.bridge.pki import TlsFiles
from octscan.bridge.transport import SessionSettings, StreamCache, open_session  # noqa: E402

SLOW_MS = 25.0


def _intervals(samples: list[tuple[float, int]]) -> dict[str, Any]:
    if len(samples) < 3:
        return {"n": len(samples)}
    a = np.array(samples, dtype=float)
    arrival = np.diff(a[:, 0]) * 1e3
    stamp = np.diff(a[:, 1]) / 1e6

    def stats(v: np.ndarray) -> dict[str, float]:
        return {"p50_ms": round(float(np.median(v)), 2),
                "p99_ms": round(float(np.percentile(v, 99)), 2),
                "max_ms": round(float(v.max()), 2)}  # fmt: skip

    return {"n": len(samples), "arrival": stats(arrival), "stamp": stats(stamp),
            f"arrival_over_{SLOW_MS:.0f}ms": int((arrival > SLOW_MS).sum())}  # fmt: skip


def _twin_rates(status: StreamCache[msg.BridgeStatus]) -> dict[str, Any]:
    """The twin's own rates over its last second (its newest status)."""
    s = status.latest()
    return {} if s is None else {"joint_loop_hz": s.joint_loop_hz, "camera_hz": s.camera_hz,
                                 "oct_hz": s.oct_hz}  # fmt: skip


def bench(rest_s: float, scans: int, settings: list[str]) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-clock-"))
    extra = [a for kv in settings for a in ("--set", kv)]
    demo, api, log = start_demo(tmp, _free_port(), "--set", "service.viser_port=0", *extra)
    session = None
    try:
        api.wait_for_bridge(timeout_s=60.0)
        api.take_control()
        found = re.search(r"the digital twin on (\S+) \(this run's certificates in (\S+)\)",
                          (tmp / "demo.log").read_text())  # fmt: skip
        assert found, "the demo did not say where its twin is"
        tls = TlsFiles.of(found.group(2), "controller")  # the run's bus takes only its own
        session = open_session(SessionSettings(connect=(found.group(1),), tls=tls))
        samples: list[tuple[float, int]] = []

        def on_bscan(scan: msg.BScan) -> None:
            samples.append((time.monotonic(), scan.header.stamp_ns))

        bscans = StreamCache(session, "twin", keys.OCT_BSCAN, msg.BScan, on_bscan)
        status = StreamCache(session, "twin", keys.STATUS, msg.BridgeStatus)
        time.sleep(1.0)
        samples.clear()
        time.sleep(rest_s)
        rest = _intervals(list(samples)) | {"twin": _twin_rates(status)}
        samples.clear()
        driver = ScanDriver(api)  # the circle, every other one reversed (alpha unwinds)
        states = [driver.scan()["state"] for _ in range(scans)]
        moving = _intervals(list(samples)) | {"twin": _twin_rates(status)}
        del bscans, status
        return {"rest_s": rest_s, "settings": settings, "scans": states, "at_rest": rest,
                "scanning": moving}  # fmt: skip
    finally:
        if session is not None:
            session.close()
        api.close()
        stop_demo(demo)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rest-s", type=float, default=10.0)
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a setting for the demo (repeatable)")  # fmt: skip
    args = ap.parse_args()
    if not args.rest_s > 0 or args.scans < 1:
        print("bench_twin_clock: --rest-s must be > 0 and --scans >= 1", file=sys.stderr)
        return 2
    result = bench(args.rest_s, args.scans, args.set)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
