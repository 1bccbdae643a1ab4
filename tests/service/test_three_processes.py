"""The three processes of ``octscan demo``, started one by one: a scan, done.

The twin's ``bridge-sim``, ``octscan controller`` and ``octscan serve`` each run as a process of
its own. Two layouts:

- across a zenoh router (zenoh-python in router mode, in this test), each with its client file
  of configs/zenoh/ (the router's address changed to a free loopback port): the layout of a
  controller on the robot PC and the web process on a workstation;
- as peers on one host with the default bus: ``tls/`` endpoints (free loopback ports), mutual
  TLS with the host's certificates, which the processes starting together make once in the
  user's config directory, and access control by role.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from octscan.client import OctscanClient
from octscan.config import load_config
from octscan.controller.process import ControllerProcess
from octscan.processes import free_loopback_port, stop_process
from octscan.service.access import Role, TokenStore
from octscan.sim.bridge_plant import BridgeProcess

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


def _client_file(name: str, endpoint: str, into: Path) -> str:
    """A copy of a shipped client file that connects to ``endpoint``."""
    text = (CONFIGS / name).read_text()
    assert "tcp/127.0.0.1:7447" in text
    path = into / name
    path.write_text(text.replace("tcp/127.0.0.1:7447", endpoint))
    return str(path)


@pytest.mark.parametrize("layout", ["router", "tls-peers"])
def test_twin_controller_and_web_process_scan_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, layout: str
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = None
    if layout == "router":
        router_conf = zenoh.Config.from_file(str(CONFIGS / "router.json5"))
        router_conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        router = zenoh.open(router_conf)
    # The processes inherit it: the host's certificates are made here, not in the real home.
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    scans = tmp_path / "scans"
    # One step per desired point (no sub-points): a short scan.
    common = [f"controller.key_file={json.dumps(str(tmp_path / 'controller.key'))}",
              f"service.recordings_dir={json.dumps(str(scans))}",
              "path.bscan_spacing_mm=1.0"]  # fmt: skip
    peers = [f"bridge.endpoint=tls/127.0.0.1:{free_loopback_port()}",
             f"controller.endpoint=tls/127.0.0.1:{free_loopback_port()}"]  # fmt: skip

    def config_with(client_file: str) -> list[str]:
        if layout == "tls-peers":
            return [*common, *peers]
        path = _client_file(client_file, endpoint, tmp_path)
        return [*common, f"bridge.zenoh_config={json.dumps(path)}"]

    tokens = TokenStore(tmp_path / "tokens.json")
    token = tokens.add("router test", Role.OPERATOR)
    port = free_loopback_port()
    bridge = BridgeProcess(load_config(None, config_with("bridge-client.json5"))
                           .model_dump(mode="json"))  # fmt: skip
    controller = ControllerProcess(load_config(None, config_with("controller-client.json5")))
    web_args = [a for o in config_with("backend-client.json5") for a in ("--set", o)]
    web = subprocess.Popen(
        [sys.executable, "-m", "octscan", "serve", "--port", str(port), *web_args,
         "--set", f"service.auth.tokens_file={json.dumps(str(tokens.path))}",
         "--set", "service.viser_port=0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        api = OctscanClient(f"http://127.0.0.1:{port}", token=token)
        deadline = time.monotonic() + 90
        while True:
            controller.check_running()
            assert web.poll() is None, web.stderr.read() if web.stderr else ""
            try:
                status = api.status()
                if (
                    status["controller_connected"]
                    and status["bridge"]["alive"]
                    and (status["telemetry"] or {}).get("q") is not None
                ):
                    break
            except Exception:  # noqa: S110  # not up yet
                pass
            assert time.monotonic() < deadline, "the three processes never met"
            time.sleep(0.2)
        api.take_control()
        api.set_path(image_points=POLYLINE)
        # As the console does before Start: the check, in the web process's worker (whose
        # start, a dry run of its own, is then over: not beside the scan's first steps).
        checked = api.check_path()
        assert checked["stretches"] and all(s["reachable"] for s in checked["stretches"]), checked
        scan_id = api.start()["id"]
        deadline = time.monotonic() + 90
        while (scan := api.scan(scan_id))["state"] not in ("done", "aborted", "fault"):
            assert time.monotonic() < deadline, scan
            time.sleep(0.1)
        assert scan["state"] == "done", scan
        metrics = api.metrics(scan_id)
        # Done, along the path. How well it tracks beside three processes and a router on two
        # cores is bench/bench_console_load.py's figure, not this test's: the bound is loose
        # (1.0 here, quiet or beside a busy loop; 0.6 once on a loaded CI machine).
        assert metrics["done"] and metrics["path_coverage"] >= 0.3, (
            f"{json.dumps(metrics)}\ncontroller: {controller.log()[-1500:]}"
        )
        # The controller wrote its recording where the web process serves it from.
        assert (scans / scan_id / "scan.mcap").is_file()
        # An E-stop reaches the controller across the router (its answer, on zenoh's thread,
        # resolves the request on the web process's event loop) and the bridge latches it.
        answer = api.estop("three-process test")
        assert answer == {"estop_engaged": True, "controller": True, "scan": None}, answer
        deadline = time.monotonic() + 10
        while api.status()["bridge"]["state"] != 2:  # the bridge's E-stop
            assert time.monotonic() < deadline, api.status()["bridge"]
            time.sleep(0.05)
        api.estop_reset()
        while api.status()["estop_engaged"]:  # released at the controller and the bridge
            assert time.monotonic() < deadline + 10, api.status()
            time.sleep(0.05)
        if layout == "tls-peers":  # one set, made by whichever process came first
            made = sorted(p.name for p in (tmp_path / "config" / "octscan" / "tls").glob("*.pem"))
            assert made == ["bridge-key.pem", "bridge.pem", "ca.pem", "controller-key.pem",
                            "controller.pem", "web-key.pem", "web.pem"], made  # fmt: skip
    finally:
        stop_process(web)
        controller.close()
        bridge.close()
        if router is not None:
            router.close()
        if web.stderr is not None:
            web.stderr.close()
    if web.returncode not in (0, -15):
        pytest.fail(f"octscan serve exited with {web.returncode}")
