"""octscan's own child processes: the twin's bridge-sim, the controller, started by a parent.

``octscan demo``, ``sim run`` over zenoh and the tests start each as ``python -m octscan <cmd>
--config <file>`` with the parent's configuration written to a temporary file. A child dies
with its parent (Linux: PR_SET_PDEATHSIG), however the parent dies.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from octscan.errors import OctscanError

_handed_out: set[int] = set()
_handed_out_lock = threading.Lock()


def free_loopback_port() -> int:
    """A loopback TCP port free now, never one this process was given before.

    The kernel may offer a port it just offered again once its socket is closed: two calls in a
    row (the service's port and the 3D view's) once gave the same port, and the second server
    could not listen.
    """
    with _handed_out_lock:
        for _ in range(1000):
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                s.bind(("127.0.0.1", 0))
                port = int(s.getsockname()[1])
            if port not in _handed_out:
                _handed_out.add(port)
                return port
    raise OctscanError("no free loopback port that this process was not given before")


class StopSignals:
    """SIGTERM and SIGINT as a flag for a process's main thread to wait on (:meth:`wait`).

    The handler only appends to a list: no lock. A handler that set a ``threading.Event`` could
    deadlock for good: Python runs it in the main thread between two bytecodes, and when that
    was inside the same Event's ``wait`` (which holds the Event's lock for a moment every time
    it wakes) the handler waited on a lock its own thread held. Twins and controllers left
    behind by a demo that died (their SIGTERM from PR_SET_PDEATHSIG) hung so, at a real-time
    priority, for hours.
    """

    def __init__(self) -> None:
        self.received: list[int] = []
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.received.append(signum)

    def wait(self, timeout_s: float | None = None, poll_s: float = 0.1) -> bool:
        """Until a signal came (True) or ``timeout_s`` passed (False)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.received:
            left = poll_s if deadline is None else min(poll_s, deadline - time.monotonic())
            if left <= 0:
                return False
            time.sleep(left)
        return True


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies, however it dies.

    A killed ``octscan demo`` must not leave its twin or its controller running.
    """
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1  # noqa: N806 - the constant's name in <sys/prctl.h>
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 5.0) -> None:
    """SIGTERM, and SIGKILL if it is still there after ``timeout_s``."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class ChildProcess:
    """``python -m octscan <command> --config <file>`` with a given configuration."""

    def __init__(
        self,
        command: str,
        config_data: dict[str, Any],
        extra_args: list[str] | None = None,
        error: type[OctscanError] = OctscanError,
    ) -> None:
        self.command = command
        self.error = error
        fd, name = tempfile.mkstemp(prefix=f"octscan-{command}-", suffix=".yaml")
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump(config_data, f)
        self.config_path = Path(name)
        self.log_path = self.config_path.with_suffix(".log")
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "octscan", command, "--config", str(self.config_path),
             *(extra_args or [])],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )  # fmt: skip

    def log(self) -> str:
        try:
            return self.log_path.read_text()[-2000:]
        except OSError:
            return ""

    def check_running(self) -> None:
        if self.proc.poll() is not None:
            raise self.error(f"{self.command} exited with {self.proc.returncode}: {self.log()}")

    def wait_for(self, ready: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Poll ``ready`` until true; the child's log in the error if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while not ready():
            self.check_running()
            if time.monotonic() >= deadline:
                raise self.error(f"{self.command}: {what} within {timeout_s:g} s: {self.log()}")
            time.sleep(0.05)

    def terminate(self) -> None:
        """Tell it to stop (SIGTERM), without waiting; :meth:`close` waits."""
        if self.proc.poll() is None:
            self.proc.terminate()

    def close(self) -> None:
        stop_process(self.proc)
        self._log.close()
        self.config_path.unlink(missing_ok=True)
        self.log_path.unlink(missing_ok=True)
