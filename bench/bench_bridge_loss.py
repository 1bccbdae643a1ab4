"""Benchmark of the service's bridge-loss watchdog: how fast it sees a bridge go, how close a
healthy bridge comes to tripping it.

    .venv/bin/python bench/bench_bridge_loss.py [--trials 10] [--scans 4] [--json out.json]

A real-time ``octscan bridge-sim`` process and a service runtime in this process (its control
loop, its recorder, its heartbeat watchdog: ``octscan.controller.bridge_watch``), no HTTP.

1. **Healthy bridge** (``--scans`` circle scans back to back): at each of the watchdog's checks
   (every 5 ms) while a scan runs, the heartbeat silence it decided on (now minus the newest
   heartbeat's send time, on this clock, after draining its queue). Its distribution is the
   margin to ``service.bridge_lost_after_s``; any loss declared during these scans is a false
   alarm. The **baseline**, read at the same moments, is what the service used before the
   watchdog: the age of the newest heartbeat by its arrival in the client's own subscription (a
   callback that needs Python's lock).
2. **Bridge lost** (``--trials``, alternately SIGKILL and SIGSTOP of the bridge, 1 s into a
   scan): from the signal to the watchdog declaring the bridge lost, and from the newest
   heartbeat's send time to that moment; the scan must end in fault with the loss latched. The
   bridge is then restarted and the latch acknowledged for the next trial.

Target: every trial's loss seen within ``service.bridge_lost_after_s`` (250 ms) + 20 ms of the
last heartbeat (the watchdog's own delay: its 5 ms checks and a busy machine); no false alarm.
The threshold is the service's alarm, which must never be false; the robot's safety is the
bridge's own hold (100 ms after the last command, bench_twin and tests/bridge). Exit status 1
otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from octscan.config import load_config
from octscan.controller.scans import FINAL_STATES
from octscan.service.access import Principal, Role
from octscan.service.assembly import local_web
from octscan.sim.bridge_plant import BridgeProcess, free_loopback_port

DETECTION_DELAY_S = 0.020
"""How long after the threshold the watchdog may see a loss (target)."""


def _stats_ms(values_s: list[float]) -> dict[str, float]:
    v = np.asarray(values_s, dtype=float) * 1e3
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median_ms": round(float(np.median(v)), 1),
        "p99_ms": round(float(np.percentile(v, 99)), 1),
        "p99_9_ms": round(float(np.percentile(v, 99.9)), 1),
        "max_ms": round(float(v.max()), 1),
    }


def _wait(predicate: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise RuntimeError(f"timed out waiting for {what}")


class Bench:
    def __init__(self, tmp: Path) -> None:
        endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        self.config = load_config(None, [f"bridge.endpoint={json.dumps(endpoint)}",
                                         "service.viser_port=0"])  # fmt: skip
        self.bridge = BridgeProcess(self.config.model_dump(mode="json"))
        self._web = local_web(self.config, tmp / "scans")
        self.web = self._web.__enter__()
        assert self.web.controller is not None
        self.runtime = self.web.controller
        self.runtime.lease.acquire(Principal("bench", Role.OPERATOR))
        rt = self.runtime
        _wait(
            lambda: rt.bridge_state()["alive"] and rt.joints.latest() is not None, 60, "the bridge"
        )

    def scan(self) -> Any:
        """The paper's circle, forward below alpha 0 and reversed above (it winds alpha 2 pi)."""
        path = self.web.set_path(preset="circle")
        if self.web.q_measured()[0] >= 0.0:
            self.web.set_path(image_points_px=path.drawn_px[::-1].tolist())
        scan = self.runtime.start()
        _wait(
            lambda: scan.stepper is not None or scan.state in FINAL_STATES, 20, "the scan's start"
        )
        return scan

    def healthy(self, scans: int) -> dict[str, Any]:
        watch, hb = self.runtime.watch, self.runtime.client.bridge_heartbeat
        silences: list[float] = []
        ages: list[float] = []
        sampling = threading.Event()
        check = watch.check

        def recorded_check() -> bool:
            """The watchdog's own decision, with the silence it decided on (after its drain)."""
            alive = check()
            if sampling.is_set():
                s, a = watch.silence_s(), hb.stats().age_s
                if s is not None and a is not None:
                    silences.append(s)
                    ages.append(a)
            return alive

        watch.check = recorded_check  # type: ignore[method-assign]  # its thread calls self.check
        losses_before = watch.losses
        states = []
        try:
            for _ in range(scans):
                scan = self.scan()
                sampling.set()
                try:
                    _wait(lambda scan=scan: scan.state in FINAL_STATES, 30, "the scan's end")
                except RuntimeError:
                    self.runtime.abort()
                    _wait(lambda scan=scan: scan.state in FINAL_STATES, 30, "the abort")
                sampling.clear()
                states.append(f"{scan.state.value}: {scan.reason}")
        finally:
            watch.check = check  # type: ignore[method-assign]
        return {
            "scans": states,
            "false_alarms": watch.losses - losses_before,
            "watchdog_silence": _stats_ms(silences),
            "baseline_arrival_age": _stats_ms(ages),
            "lost_after_ms": self.config.service.bridge_lost_after_s * 1e3,
        }

    def trial(self, how: signal.Signals) -> dict[str, Any]:
        runtime = self.runtime
        scan = self.scan()
        time.sleep(1.0)
        losses = runtime.watch.losses
        t_signal = time.time()
        os.kill(self.bridge.proc.pid, how)
        _wait(lambda: runtime.watch.losses > losses, 5, "the loss")
        lost_at = runtime.watch.lost_at_s or float("nan")
        silence = runtime.watch.lost_silence_s or float("nan")
        _wait(lambda: scan.state in FINAL_STATES, 30, "the scan's fault")
        result = {
            "signal": how.name,
            "seen_after_signal_ms": round((lost_at - t_signal) * 1e3, 1),
            "seen_after_last_heartbeat_ms": round(silence * 1e3, 1),
            "scan": f"{scan.state.value}: {scan.reason}",
            "latched": (runtime.latched() or {}).get("service") is not None,
        }
        if how == signal.SIGSTOP:
            os.kill(self.bridge.proc.pid, signal.SIGKILL)
        self.bridge.proc.wait(timeout=10)
        self.bridge.close()
        self.bridge = BridgeProcess(self.config.model_dump(mode="json"))
        _wait(lambda: runtime.bridge_state()["alive"], 60, "the restarted bridge")
        runtime.acknowledge("bench")
        return result

    def close(self) -> None:
        self._web.__exit__(None, None, None)
        self.bridge.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--scans", type=int, default=4)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="octscan-bench-loss-") as tmp:
        bench = Bench(Path(tmp))
        try:
            healthy = bench.healthy(args.scans)
            print(json.dumps({"healthy": healthy}, indent=2), flush=True)
            trials = [bench.trial(signal.SIGKILL if i % 2 == 0 else signal.SIGSTOP)
                      for i in range(args.trials)]  # fmt: skip
        finally:
            bench.close()
    after_hb = [t["seen_after_last_heartbeat_ms"] / 1e3 for t in trials]
    after_sig = [t["seen_after_signal_ms"] / 1e3 for t in trials]
    report = {
        "healthy": healthy,
        "trials": trials,
        "seen_after_last_heartbeat": _stats_ms(after_hb),
        "seen_after_signal": _stats_ms(after_sig),
    }
    print(json.dumps({k: v for k, v in report.items() if k != "healthy"}, indent=2))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    ok = (
        max(after_hb) <= healthy["lost_after_ms"] / 1e3 + DETECTION_DELAY_S
        and healthy["false_alarms"] == 0
        and all(t["scan"].startswith("fault") and t["latched"] for t in trials)
    )
    print("targets met" if ok else "TARGET MISSED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
