"""The service on a real-time twin, for the service's and the security tests: one bridge-sim,
one controller (their conftest.py files import the fixtures from here).

The controller runs in the test process (``split=False``: the tests reach into its runtime) or
as an ``octscan controller`` process of its own (``split=True``: as ``octscan demo`` runs it).
"""

from __future__ import annotations

import gc
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from octscan.config import Config, load_config
from octscan.controller.process import ControllerProcess
from octscan.realtime import CONTROLLER_NICE, set_process_nice
from octscan.service.access import Role, TokenStore
from octscan.service.app import create_app
from octscan.service.assembly import local_web, remote_web
from octscan.sim.bridge_plant import BridgeProcess, free_loopback_port

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]
FINAL = ("done", "aborted", "fault", "stalled")
"""A scan's final states."""


@contextmanager
def service_on_twin(
    recordings: Path, *overrides: str, split: bool = False
) -> Iterator[tuple[TestClient, Any, Config]]:
    """A bridge-sim on a free loopback port, a controller and a web runtime seeing it.

    Yields the client, the runtime and the configuration. The client is an operator's holding
    the control lease; ``client.tokens`` is the token store (for tests that need other roles),
    ``client.web`` the web runtime (:class:`~octscan.service.web.WebRuntime`). The runtime is
    the controller's (:class:`~octscan.controller.runtime.ControllerRuntime`) when it runs in
    this process, the web runtime with ``split``.
    """
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    controller_endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    config = load_config(None, [
        f"bridge.endpoint={json.dumps(endpoint)}",
        f"controller.endpoint={json.dumps(controller_endpoint)}",
        f"controller.key_file={json.dumps(str(recordings / 'controller.key'))}",
        f"service.recordings_dir={json.dumps(str(recordings))}",
        # The paper's setup: one step, one B-scan, per desired point (tests/conftest.py): the
        # scans last as long as the tests were written for (a circle ~7 s, not ~45 s).
        "path.bscan_spacing_mm=1.0",
        *overrides,
    ])  # fmt: skip
    # As `octscan serve` does (cli._freeze_heap): the heap so far out of the collector's reach.
    # Here it is the whole test session's; a full collection of it holds the interpreter lock
    # for hundreds of ms (a scan's loop stalled 0.6 s late in a full run: the bridge latched
    # command_timeout).
    gc.collect()
    gc.freeze()
    bridge = BridgeProcess(config.model_dump(mode="json"))
    controller = ControllerProcess(config) if split else None
    nice_before = os.getpriority(os.PRIO_PROCESS, 0)
    if not split:
        # The controller in this process at `octscan controller`'s niceness, as its threads
        # start (they inherit the calling thread's): beside a busy job on two cores, at an
        # ordinary one, its loop waited behind the interpreter's lock held by a preempted
        # thread of its own and the bridge's watchdog tripped (a fresh clone's run).
        set_process_nice(CONTROLLER_NICE)
    web_context = remote_web(config) if split else local_web(config, recordings)
    web = web_context.__enter__()
    runtime: Any = web if web.controller is None else web.controller
    if split and not web.link.wait_connected(60):  # type: ignore[attr-defined]
        pytest.fail(f"the controller never came up: {controller.log() if controller else ''}")
    # The workers' start (imports, the check's scenario: seconds of CPU) done before the first
    # scan, not beside it on two cores (a first scan tracked at half rate, 15.7 px, beside it).
    web.wait_workers()
    if web.controller is not None:
        web.controller.wait_workers()
    runtime.test_bridge = bridge  # for the fault-injection tests
    runtime.test_controller = controller
    tokens = TokenStore(recordings / "tokens.json")
    token = tokens.add("test operator", Role.OPERATOR)
    try:
        client = local_client(create_app(web, tokens=tokens),
                            headers={"authorization": f"Bearer {token}"})  # fmt: skip
        client.tokens = tokens  # type: ignore[attr-defined]
        client.web = web  # type: ignore[attr-defined]
        assert client.post("/api/lease").status_code == 200
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            status = client.get("/api/status").json()
            # Alive, its joint state turned into telemetry, and its status (published on change)
            # received: the tests read all three.
            if (
                status["bridge"]["alive"]
                and (status["telemetry"] or {}).get("q") is not None
                and web.client.status.latest() is not None
                and status["controller_connected"]
            ):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the service never saw the twin")
        yield client, runtime, config
    finally:
        web_context.__exit__(None, None, None)
        if controller is not None:
            controller.close()
        bridge.close()
        gc.unfreeze()
        os.setpriority(os.PRIO_PROCESS, 0, nice_before)


LOCAL_BASE_URL = "http://127.0.0.1"
"""What a browser on the service's machine sends as its Host (the app checks it: TestClient's
own "testserver" is no host of the service's)."""


class LocalClient(TestClient):
    """A TestClient as a local client reaches the app: ``Host: 127.0.0.1``, its WebSockets too
    (TestClient's own open ``ws://testserver`` whatever its base URL)."""

    def websocket_connect(self, url: str, *args: Any, **kwargs: Any) -> Any:
        if url.startswith("/"):
            url = LOCAL_BASE_URL.replace("http://", "ws://") + url
        return super().websocket_connect(url, *args, **kwargs)


def local_client(app: Any, **kwargs: Any) -> TestClient:
    """A :class:`LocalClient` of ``app``."""
    return LocalClient(app, base_url=LOCAL_BASE_URL, **kwargs)


def wait_final(
    client: TestClient, scan_id: str, timeout_s: float = 60.0, files: bool = True
) -> dict[str, Any]:
    """The scan's summary once it is done, aborted, in fault or stalled (and, with ``files``,
    once its files are written: they come just after the final state, the report last)."""
    deadline = time.monotonic() + timeout_s
    s: dict[str, Any] = {}
    while time.monotonic() < deadline:
        s = client.get(f"/api/scans/{scan_id}").json()
        if s["state"] in FINAL and not (files and s["report"] == "pending"):
            return dict(s)
        time.sleep(0.1)
    status = client.get("/api/status").json()
    telemetry = {k: (status.get("telemetry") or {}).get(k) for k in ("mode", "why_still", "k")}
    raise AssertionError(f"scan {scan_id} did not end within {timeout_s:g} s: {s}; loop "
                         f"{status.get('loop_hz')} Hz, {telemetry}")  # fmt: skip


@pytest.fixture(scope="session")
def twin_service() -> Any:
    """:func:`service_on_twin`, for module fixtures (``with twin_service(dir) as (...)``)."""
    return service_on_twin


def wait_until(predicate: Any, timeout_s: float = 10.0) -> Any:
    """Poll ``predicate`` every 20 ms until it returns something true; that value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError("timed out")


@pytest.fixture(scope="session")
def until() -> Any:
    """:func:`wait_until`."""
    return wait_until


@pytest.fixture(scope="session")
def scan_end() -> Any:
    """:func:`wait_final`."""
    return wait_final


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """One twin and one service for a test module: its operator client, runtime, config and
    :func:`wait_final` (a module may define its own ``service`` instead)."""
    with service_on_twin(tmp_path_factory.mktemp("scans")) as (client, runtime, config):
        yield {"client": client, "runtime": runtime, "config": config, "wait": wait_final}
