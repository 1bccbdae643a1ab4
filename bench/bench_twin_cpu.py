"""CPU cost of the digital twin in real time: ``octscan bridge-sim`` with a frame/B-scan subscriber.

    .venv/bin/python bench/bench_twin_cpu.py [--seconds 20] [--runs 3] [--json out.json]

Each run starts an ``octscan bridge-sim`` process at its default rates (joints 500 Hz, camera
30 Hz JPEG, OCT 50 Hz, heartbeats 50 Hz) on a free loopback port, subscribes in this process to
its endoscope frames and B-scans (as a backend does: ``open_session`` + ``StreamCache``; the
bench only counts them, so its own decoding does not compete with the twin for the CPU), waits
for the first B-scan and 2 s of warm-up, then measures over ``--seconds``:

- the twin's CPU time (``utime + stime`` of /proc/PID/stat, all its threads, and its child
  processes': the camera's renders run in one, ``octscan.twin.camera_process``) over the
  window, as a percentage of one core;
- per stream (camera, OCT, joint states, bridge heartbeat): the achieved rate and the seq gaps
  (messages lost between the first and last received);
- the bridge's own status rates (joint loop, camera, OCT).

With ``--runs N`` it repeats on a fresh process and reports the median CPU %. With
``--backend scanning`` a backend in this process runs the paper's circle scans over the bridge
during the window, scan after scan (commands at 50 Hz: the robot and its camera move, so every
frame is rendered); ``idle`` (default) only subscribes, and the robot holds.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from octscan.bridge import keys
from octscan.bridge.messages import BridgeStatus, BScan, EndoscopeFrame, Heartbeat, JointState
from octscan.bridge.transport import StreamCache, open_session, session_settings
from octscan.config import load_config
from octscan.processes import free_loopback_port, stop_process
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

_TICKS = os.sysconf("SC_CLK_TCK")
WARMUP_S = 2.0
STREAMS = {
    "camera": (keys.CAMERA_FRAME, EndoscopeFrame),
    "oct": (keys.OCT_BSCAN, BScan),
    "joint_state": (keys.STATE_JOINTS, JointState),
    "heartbeat": (keys.HEARTBEAT_BRIDGE, Heartbeat),
}


def _stat(pid: int) -> list[str]:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (all threads) and of its live descendants [s]."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                children.setdefault(int(_stat(int(entry))[1]), []).append(int(entry))
            except OSError:
                continue  # ended meanwhile
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            fields = _stat(p)
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
        todo += children.get(p, [])
    return total / _TICKS


class _Counter:
    """Arrival times and seqs of one stream while recording."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.recording = False
        self.samples: list[tuple[float, int]] = []

    def on_message(self, m: Any) -> None:
        if self.recording:
            t = time.monotonic()
            with self.lock:
                self.samples.append((t, m.header.seq))

    def summary(self, window_s: float) -> dict[str, object]:
        with self.lock:
            s = list(self.samples)
        if len(s) < 2:
            return {"received": len(s)}
        seqs = [q for _, q in s]
        return {
            "received": len(s),
            "rate_hz": round(len(s) / window_s, 2),
            "seq_gaps": int(sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:], strict=False))),
        }


class _Scanner:
    """The backend's circle scans over the bridge, one after another, until stopped."""

    def __init__(self, endpoint: str) -> None:
        self.config = load_config(
            None,
            [
                f"bridge.endpoint={json.dumps(endpoint)}",
                "sim.transport=bridge",
                "sim.bridge_process=connect",
            ],
        )
        self.stop = threading.Event()
        self.steps = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.is_set():
            result = run_scan(build_scenario(self.config))
            self.steps += len(result.timeline["step"])


def one_run(seconds: float, extra: list[str], backend: str = "idle") -> dict[str, object]:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    bridge = subprocess.Popen(
        [sys.executable, "-m", "octscan", "bridge-sim", "--endpoint", endpoint, *extra],
        stderr=subprocess.DEVNULL,
    )
    config = load_config(None, [f"bridge.endpoint={json.dumps(endpoint)}"])
    session = open_session(session_settings(config, "backend"))
    counters = {name: _Counter() for name in STREAMS}
    caches: list[StreamCache[Any]] = [
        StreamCache(session, "twin", suffix, kind, counters[name].on_message)
        for name, (suffix, kind) in STREAMS.items()
    ]
    status = StreamCache(session, "twin", keys.STATUS, BridgeStatus)
    try:
        deadline = time.monotonic() + 30
        while caches[1].latest() is None:
            if time.monotonic() > deadline or bridge.poll() is not None:
                raise RuntimeError("bridge-sim sent no B-scan within 30 s")
            time.sleep(0.1)
        scanner = _Scanner(endpoint) if backend == "scanning" else None
        if scanner is not None:
            scanner.thread.start()
        time.sleep(WARMUP_S)
        for c in counters.values():
            c.recording = True
        cpu0, t0, steps0 = cpu_seconds(bridge.pid), time.monotonic(), 0
        if scanner is not None:
            steps0 = scanner.steps
        time.sleep(seconds)
        cpu1, t1 = cpu_seconds(bridge.pid), time.monotonic()
        for c in counters.values():
            c.recording = False
        window = t1 - t0
        if scanner is not None:
            scanner.stop.set()
            scanner.thread.join(timeout=30)
        st = status.latest()
        if scanner is not None:  # scans completed in the window (steps counted per scan)
            out_steps = round((scanner.steps - steps0) / window, 1)
        out: dict[str, object] = {
            "backend": backend,
            "window_s": round(window, 2),
            "twin_cpu_percent_of_core": round(100.0 * (cpu1 - cpu0) / window, 1),
            "streams": {name: c.summary(window) for name, c in counters.items()},
        }
        if scanner is not None:
            out["control_steps_per_s"] = out_steps
        if st is not None:
            out["bridge_status_hz"] = {
                "joint_loop": round(st.joint_loop_hz, 1),
                "camera": round(st.camera_hz, 1),
                "oct": round(st.oct_hz, 1),
            }
        return out
    finally:
        for c in [*caches, status]:
            c.close()
        session.close()
        bridge.send_signal(signal.SIGTERM)
        try:
            bridge.wait(timeout=10)
        except subprocess.TimeoutExpired:
            stop_process(bridge)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="measured window per run")
    parser.add_argument("--runs", type=int, default=1, help="runs on fresh processes (median)")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="passed to bridge-sim as --set",
    )  # fmt: skip
    parser.add_argument("--backend", choices=("idle", "scanning"), default="idle")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    extra = [a for kv in args.overrides for a in ("--set", kv)]
    runs = []
    for k in range(args.runs):
        run = one_run(args.seconds, extra, args.backend)
        runs.append(run)
        print(f"run {k + 1}: twin CPU {run['twin_cpu_percent_of_core']} % of a core",
              file=sys.stderr)  # fmt: skip
    cpu = [float(r["twin_cpu_percent_of_core"]) for r in runs]  # type: ignore[arg-type]
    results = {
        "seconds": args.seconds,
        "backend": args.backend,
        "cpu_count": os.cpu_count(),
        "twin_cpu_percent_of_core_median": round(statistics.median(cpu), 1),
        "twin_cpu_percent_of_core_runs": cpu,
        "runs": runs,
    }
    text = json.dumps(results, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
