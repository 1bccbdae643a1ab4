"""Stopping octscan's processes: a signal always ends them, and a dead demo leaves no child.

A twin and a controller that outlived their demo (SIGTERM from PR_SET_PDEATHSIG, handled by a
handler that waited on a lock its own thread held: octscan.processes.StopSignals) ran on at a
real-time priority for hours. That race needs a signal in a window of microseconds, which these
tests do not reproduce at will; they hold the claims: a storm of signals ends the twin cleanly,
and a SIGKILLed demo's twin, controller and workers are gone within seconds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from octscan.processes import free_loopback_port

CLI = [sys.executable, "-m", "octscan"]


def _wait_line(proc: subprocess.Popen[str], text: str, timeout_s: float = 60.0) -> str:
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line and proc.poll() is not None:
            break
        seen.append(line)
        if text in line:
            return line
    raise AssertionError(f"no line with {text!r}: {''.join(seen)[-2000:]}")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        out += [int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_storm_of_sigterms_stops_the_twin_cleanly() -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    proc = subprocess.Popen(
        [*CLI, "bridge-sim", "--endpoint", endpoint],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        _wait_line(proc, f"on {endpoint}, realtime")
        for _ in range(200):  # one signal every millisecond, whatever the main thread is doing
            proc.send_signal(signal.SIGTERM)
            time.sleep(0.001)
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        assert proc.stderr is not None
        rest = proc.stderr.read()
        proc.stderr.close()
    assert "stopped" in rest and "Traceback" not in rest, rest


def test_a_killed_demo_leaves_no_twin_and_no_controller(tmp_path: Path) -> None:
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp_path / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    demo = subprocess.Popen(
        [*CLI, "demo", "--port", str(free_loopback_port()), "--set", "service.viser_port=0",
         "--set", f"service.recordings_dir={json.dumps(str(tmp_path / 'scans'))}"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    children: list[int] = []
    try:
        _wait_line(demo, "octscan serve: http://")  # the twin and the controller are up
        children = _children(demo.pid)
        assert len(children) >= 2, children
        demo.send_signal(signal.SIGKILL)
        demo.wait(timeout=10)
        deadline = time.monotonic() + 20
        while (alive := [c for c in children if _alive(c)]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive, f"left running after the demo was killed: {alive}"
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        for c in children:
            if _alive(c):
                os.kill(c, signal.SIGKILL)
        if demo.stderr is not None:
            demo.stderr.close()
