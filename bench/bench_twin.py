"""Benchmark of the digital twin (issue 3): real-time sensor timing, lock-step speed, render cost.

    .venv/bin/python bench/bench_twin.py [--seconds 20] [--json out.json]

1. **Render cost**: the endoscope renderer, its JPEG encoding and the B-scan synthesizer, per
   frame (median, p99).
2. **Real time**: an ``octscan bridge-sim`` process at its default rates (camera 30 Hz, OCT
   50 Hz, joints 500 Hz). A backend in this process receives every frame and B-scan and decodes
   it, first idle (baseline), then while it runs circle scans at 50 Hz over the bridge. Reported
   per stream: achieved rate, seq gaps (frames lost), and the jitter of the frame intervals,
   |interval - period|, on the capture stamps and on the arrival times; target p99 <= 10 ms.
3. **Lock-step**: the paper's circle in process (baseline), then over a lock-step twin with no
   image subscriber (the twin renders nothing nobody receives) and with a consumer of every frame
   and B-scan: wall time against simulated time (faster than real time when the ratio is < 1).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from octscan.bridge import keys
from octscan.bridge.messages import BridgeStatus, BScan, EndoscopeFrame, Heartbeat
from octscan.bridge.transport import StreamCache, open_session, session_settings
from octscan.config import load_config
from octscan.scan.metrics import scan_metrics
from octscan.scan.scenario import build_scenario
from octscan.sim.bridge_plant import BridgeProcess, free_loopback_port
from octscan.sim.runner import run_scan


def _stats_ms(values: list[float] | np.ndarray) -> dict[str, float]:
    v = np.asarray(values, dtype=float) * 1e3
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "p50_ms": round(float(np.median(v)), 3),
        "p99_ms": round(float(np.percentile(v, 99)), 3),
        "max_ms": round(float(v.max()), 3),
    }


def render_cost(n: int) -> dict[str, object]:
    from octscan.twin.simulator import TwinSimulator

    sim = TwinSimulator(load_config(None))
    truth = sim.truth()
    frame_s, encode_s, bscan_s = [], [], []
    for _ in range(n):
        t0 = time.perf_counter()
        sim.endoscope_frame(truth)  # render + JPEG
        frame_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sim.bscan(truth)
        bscan_s.append(time.perf_counter() - t0)
    from octscan.twin.endoscope_render import EndoscopeScene, render_endoscope

    sc = sim.scenario
    scene = EndoscopeScene(
        camera=sim.true_camera,
        camera_position_c0_mm=truth.camera_position_c0_mm,
        model=sim.true_model,
        q_ins=truth.q_true[:3],
        plane=sc.plane,
    )
    image = render_endoscope(scene, sim.render_settings, sim.render_rng).image_bgr
    render_only = []
    for _ in range(n):
        t0 = time.perf_counter()
        render_endoscope(scene, sim.render_settings, sim.render_rng)
        render_only.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        encode_s.append(time.perf_counter() - t0)
    return {
        "endoscope_render": _stats_ms(render_only),
        "jpeg_encode_q90": _stats_ms(encode_s),
        "endoscope_frame_total": _stats_ms(frame_s),
        "bscan_synthesize": _stats_ms(bscan_s),
    }


class _Recorder:
    """Receives frames and B-scans as a backend would: arrival time, stamp, seq, decoded."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames: list[tuple[float, int, int]] = []
        self.bscans: list[tuple[float, int, int]] = []
        self.recording = False

    def on_frame(self, m: EndoscopeFrame) -> None:
        t = time.monotonic()
        cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_COLOR)
        if self.recording:
            with self.lock:
                self.frames.append((t, m.header.stamp_ns, m.header.seq))

    def on_bscan(self, m: BScan) -> None:
        t = time.monotonic()
        np.frombuffer(m.data, np.uint8).reshape(m.depth_samples, m.a_lines).mean()
        if self.recording:
            with self.lock:
                self.bscans.append((t, m.header.stamp_ns, m.header.seq))

    def reset(self) -> None:
        with self.lock:
            self.frames, self.bscans = [], []


def _timing(
    samples: list[tuple[float, int, int]], period_s: float, seconds: float
) -> dict[str, object]:
    if len(samples) < 3:
        return {"received": len(samples)}
    arrival = np.array([s[0] for s in samples])
    stamp = np.array([s[1] for s in samples]) * 1e-9
    seq = np.array([s[2] for s in samples])
    gaps = int(np.sum(np.diff(seq) - 1))
    return {
        "rate_hz": round((len(samples) - 1) / (arrival[-1] - arrival[0]), 2),
        "seq_gaps": gaps,
        "jitter_capture": _stats_ms(np.abs(np.diff(stamp) - period_s)),
        "jitter_arrival": _stats_ms(np.abs(np.diff(arrival) - period_s)),
        "seconds": seconds,
    }


def realtime(seconds: float) -> dict[str, object]:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    bridge = subprocess.Popen(
        [sys.executable, "-m", "octscan", "bridge-sim", "--endpoint", endpoint],
        stderr=subprocess.DEVNULL,
    )
    config = load_config(None, [f"bridge.endpoint={json.dumps(endpoint)}"])
    recorder = _Recorder()
    # A plain session (no backend liveliness token): the backend proper is the scan below.
    session = open_session(session_settings(config, "backend"))
    caches = [
        StreamCache(session, "twin", keys.CAMERA_FRAME, EndoscopeFrame, recorder.on_frame),
        StreamCache(session, "twin", keys.OCT_BSCAN, BScan, recorder.on_bscan),
    ]
    status_cache = StreamCache(session, "twin", keys.STATUS, BridgeStatus)
    out: dict[str, object] = {}
    try:
        deadline = time.monotonic() + 30
        while caches[1].latest() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        tw = config.twin
        for phase in ("idle_backend", "backend_scanning"):
            recorder.reset()
            recorder.recording = True
            t0 = time.monotonic()
            steps = 0
            if phase == "idle_backend":
                time.sleep(seconds)
            else:
                # The backend's control loop at 50 Hz over the same bridge, scan after scan.
                scan_cfg = load_config(
                    None,
                    [
                        f"bridge.endpoint={json.dumps(endpoint)}",
                        "sim.transport=bridge",
                        "sim.bridge_process=connect",
                    ],
                )
                while time.monotonic() - t0 < seconds:
                    result = run_scan(build_scenario(scan_cfg))
                    steps += len(result.timeline["step"])
            elapsed = time.monotonic() - t0
            recorder.recording = False
            with recorder.lock:
                out[phase] = {
                    "camera": _timing(recorder.frames, 1 / tw.camera_rate_hz, elapsed),
                    "oct": _timing(recorder.bscans, 1 / tw.oct_rate_hz, elapsed),
                    "control_steps_per_s": round(steps / elapsed, 1) if steps else 0.0,
                }
        status = status_cache.latest()
        if status is not None:
            out["bridge_status"] = {
                "joint_loop_hz": round(status.joint_loop_hz, 1),
                "camera_hz": round(status.camera_hz, 1),
                "oct_hz": round(status.oct_hz, 1),
            }
    finally:
        for c in [*caches, status_cache]:
            c.close()
        session.close()
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(timeout=10)
    return out


def _scan_row(overrides: list[str]) -> dict[str, float]:
    t0 = time.perf_counter()
    metrics = scan_metrics(run_scan(build_scenario(load_config(None, overrides))))
    total = time.perf_counter() - t0
    return {
        "steps": metrics["steps"],
        "scan_loop_s": round(metrics["wall_time_s"], 3),
        "with_startup_s": round(total, 3),
        "simulated_s": metrics["simulated_time_s"],
        "wall_over_simulated": round(metrics["wall_time_s"] / metrics["simulated_time_s"], 3),
        "image_err_px_mean": metrics["image_err_px_mean"],
    }


def lockstep() -> dict[str, object]:
    """The circle in process (baseline), and over a lock-step twin without and with images."""
    out: dict[str, object] = {"in_process_baseline": _scan_row([])}
    bridged = ["sim.transport=bridge", "twin.time_mode=lockstep"]
    out["bridge_no_image_subscriber"] = _scan_row(bridged)
    # With a consumer of every frame and B-scan, the twin renders them all.
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    common = [f"bridge.endpoint={json.dumps(endpoint)}", "twin.time_mode=lockstep"]
    bridge = BridgeProcess(load_config(None, common).model_dump(mode="json"))
    recorder = _Recorder()
    recorder.recording = True
    session = open_session(session_settings(load_config(None, common), "backend"))
    caches = [
        StreamCache(session, "twin", keys.CAMERA_FRAME, EndoscopeFrame, recorder.on_frame),
        StreamCache(session, "twin", keys.OCT_BSCAN, BScan, recorder.on_bscan),
        StreamCache(session, "twin", keys.HEARTBEAT_BRIDGE, Heartbeat),
    ]
    try:
        caches[2].wait_for_next(30.0)  # connected before the scan starts
        row = _scan_row([*common, "sim.transport=bridge", "sim.bridge_process=connect"])
        row["frames_received"] = len(recorder.frames)
        row["bscans_received"] = len(recorder.bscans)
        out["bridge_rendering_all_images"] = row
    finally:
        for c in caches:
            c.close()
        session.close()
        bridge.close()
    base = out["in_process_baseline"]["scan_loop_s"]  # type: ignore[index]
    for name in ("bridge_no_image_subscriber", "bridge_rendering_all_images"):
        out[name]["over_in_process"] = round(out[name]["scan_loop_s"] / base, 1)  # type: ignore[index]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="per real-time phase")
    parser.add_argument("--frames", type=int, default=200, help="renders for the cost figures")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    results = {
        "render_cost": render_cost(args.frames),
        "lockstep": lockstep(),
        "realtime": realtime(args.seconds),
    }
    text = json.dumps(results, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
