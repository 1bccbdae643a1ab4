"""Benchmark of the E-stop: from the API call to the twin holding.

    .venv/bin/python bench/bench_estop.py [--trials 30] [--json out.json]

An ``octscan demo`` (real-time twin and service) runs the polyline; 0.6 s into each scan this
process calls ``POST /api/estop`` and, on its own zenoh session at the twin's endpoint, waits for
the twin's joint state to say ``MOTION_STOPPED`` (the twin's E-stop latched: every target is
its measured position). The time from just before the call to the receipt of that state is the
figure; the robot is reset (``POST /api/estop/reset``) and the next trial starts. Each trial
also times a ``GET /api/status`` just before, as the baseline: the HTTP round trip alone.

Target: p99 <= 50 ms. Exit status 1 if missed (or a trial never saw the stop).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import _free_port, start_demo, stop_demo  # noqa: E402
from octscan.bridge import keys  # noqa: E402
from octscan.bridge import messages as msg  # noqa: E402
from octscan.bridge.pki import TlsFiles
from octscan.bridge.transport import SessionSettings, StreamCache, open_session  # noqa: E402

TARGET_P99_MS = 50.0
POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


def _stats(values_ms: list[float]) -> dict[str, float]:
    a = np.array(values_ms)

    def r(v: float) -> float:
        return round(float(v), 2)

    return {"median_ms": r(np.median(a)), "p99_ms": r(np.percentile(a, 99)), "max_ms": r(a.max()),
            "n": len(a)}  # fmt: skip


def bench(trials: int) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-estop-"))
    demo, api, log = start_demo(tmp, _free_port(), "--set", "service.viser_port=0")
    session = None
    try:
        api.wait_for_bridge(timeout_s=60.0)
        api.take_control()
        found = re.search(r"the digital twin on (\S+) \(this run's certificates in (\S+)\)",
                          (tmp / "demo.log").read_text())  # fmt: skip
        assert found, "the demo did not say where its twin is"
        tls = TlsFiles.of(found.group(2), "controller")  # the run's bus takes only its own
        session = open_session(SessionSettings(connect=(found.group(1),), tls=tls))
        stopped = threading.Event()

        def on_state(state: msg.JointState) -> None:
            if state.motion == msg.JointState.MOTION_STOPPED:
                stopped.set()

        joints = StreamCache(session, "twin", keys.STATE_JOINTS, msg.JointState, on_state)
        estop_ms: list[float] = []
        status_ms: list[float] = []
        missed = 0
        for i in range(trials):
            api.set_path(image_points=POLYLINE if i % 2 == 0 else POLYLINE[::-1])
            scan_id = api.start()["id"]
            time.sleep(0.6)
            t0 = time.perf_counter()
            api.status()
            status_ms.append((time.perf_counter() - t0) * 1e3)
            stopped.clear()
            t0 = time.perf_counter()
            api.estop("bench")
            if stopped.wait(2.0):
                estop_ms.append((time.perf_counter() - t0) * 1e3)
            else:
                missed += 1
            api.wait(scan_id, timeout_s=10)
            api.estop_reset()
            time.sleep(0.3)
        del joints
        out = {"trials": trials, "missed": missed, "estop_to_twin_holding": _stats(estop_ms),
               "baseline_get_status": _stats(status_ms)}  # fmt: skip
        out["ratio_median_to_baseline"] = round(
            out["estop_to_twin_holding"]["median_ms"] / out["baseline_get_status"]["median_ms"], 2
        )
        return out
    finally:
        if session is not None:
            session.close()
        api.close()
        stop_demo(demo)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    result = bench(args.trials)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    ok = result["missed"] == 0 and result["estop_to_twin_holding"]["p99_ms"] <= TARGET_P99_MS
    print(f"target (p99 <= {TARGET_P99_MS} ms, no trial missed): {'met' if ok else 'MISSED'}",
          file=sys.stderr)  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
