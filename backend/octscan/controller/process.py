"""``octscan controller``: the real-time process, and how a parent starts one.

It joins zenoh (listening on ``controller.endpoint`` for the web process and connecting to the
bridge at ``bridge.endpoint``, or through ``bridge.zenoh_config``'s router), runs one
:class:`~octscan.controller.runtime.ControllerRuntime` and serves it
(:class:`~octscan.controller.server.ControllerServer`) until SIGTERM or SIGINT.
"""

from __future__ import annotations

import gc
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from octscan.bridge.transport import SessionSettings, open_session, tls_files
from octscan.config import Config
from octscan.controller.api import ControllerApi, LeaseMirror
from octscan.controller.auth import Verifier, key_file, load_or_create_key
from octscan.controller.runtime import ControllerRuntime
from octscan.controller.server import LIVELINESS_CONTROLLER, ControllerServer
from octscan.errors import ConfigError
from octscan.processes import ChildProcess, StopSignals
from octscan.realtime import CONTROLLER_NICE, set_process_nice


def controller_session(config: Config, role: str) -> zenoh.Session:
    """The zenoh session of the controller (``role`` "controller") or of the web process.

    Peer mode on loopback: the controller listens on ``controller.endpoint`` and connects to
    the bridge; the web process connects to both. With ``bridge.zenoh_config`` every process
    is a client of the router that file names.
    """
    b, c = config.bridge, config.controller
    if b.zenoh_config:
        return open_session(SessionSettings(config_file=b.zenoh_config))
    tls = tls_files(config, role)
    if (tls is not None) != c.endpoint.startswith("tls/"):
        raise ConfigError("controller.endpoint", f"{c.endpoint} and bridge.endpoint "
                          f"{b.endpoint}: both tls/ or both tcp/")  # fmt: skip
    if role == "controller":
        return open_session(SessionSettings(listen=(c.endpoint,), connect=(b.endpoint,), tls=tls))
    return open_session(SessionSettings(connect=(b.endpoint, c.endpoint), tls=tls))


def warm_up(runtime: ControllerRuntime) -> None:
    """Run the controller's code paths once before the first scan (a short dry run).

    A fresh process's first QP setup and first compiled-kernel calls take hundreds of ms; a
    first scan that paid for them beside the twin started late on its first steps.
    """
    from octscan.scan.path_check import check_path, scan_path_of
    from octscan.scan.scan_path import scan_scenario

    base = runtime.base
    check_path(scan_scenario(base, scan_path_of(base)), max_total_steps=20)


def run_controller(config: Config, log: Any = None) -> int:
    """Run the controller until SIGTERM or SIGINT."""
    say = log or (lambda line: print(f"octscan controller: {line}", file=sys.stderr, flush=True))
    # First, before any thread starts (zenoh's, the loop's): they all inherit it.
    priority = set_process_nice(CONTROLLER_NICE)
    verifier = Verifier(load_or_create_key(key_file(config)),
                        config.controller.request_max_age_s)  # fmt: skip
    session = controller_session(config, "controller")
    lease = LeaseMirror(config.service.auth.enable_timeout_s,
                        config.controller.lease_silent_after_s)  # fmt: skip
    runtime = ControllerRuntime(config, Path(config.service.recordings_dir), lease, session,
                                realtime=True)  # fmt: skip
    warm_up(runtime)
    runtime.wait_workers()  # the report worker's start, before the first scan beside it
    server = ControllerServer(session, ControllerApi(runtime, lease), verifier)
    # The scenario, the models, the modules: out of the collector's passes (a full collection
    # of a large heap holds the interpreter lock for hundreds of ms).
    gc.collect()
    gc.freeze()
    stop = StopSignals()
    where = config.bridge.zenoh_config or (
        f"listening on {config.controller.endpoint}, bridge at {config.bridge.endpoint}"
    )
    if runtime.realtime_threads is not None:
        runtime.realtime_threads.raise_new(time.monotonic())
        priority += f", {runtime.realtime_threads.describe()}, the loop {runtime.loop_priority}"
    say(f"robot '{config.bridge.robot_id}', {where}; recordings in "
        f"{config.service.recordings_dir}; {priority}")  # fmt: skip
    try:
        stop.wait()
    finally:
        server.close()
        runtime.close()
        session.close()
    return 0


class ControllerProcess(ChildProcess):
    """An ``octscan controller`` child process with a given configuration."""

    def __init__(self, config: Config) -> None:
        super().__init__("controller", config.model_dump(mode="json"))
        self.robot = config.bridge.robot_id

    def wait_ready(self, session: zenoh.Session, timeout_s: float = 60.0) -> None:
        """Until its liveliness token is seen on ``session`` (its runtime and server are up)."""
        from octscan.bridge import keys

        key = keys.key(self.robot, LIVELINESS_CONTROLLER)
        self.wait_for(lambda: any(True for _ in session.liveliness().get(key, timeout=0.5)),
                      timeout_s, "not up")  # fmt: skip
