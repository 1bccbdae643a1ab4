"""Connectivity: the shipped zenoh configurations work (loopback only, scouting off).

The router configuration is exercised for real: a router session (zenoh-python opens one in
router mode), the twin and the backend as clients of it, each from its file in configs/zenoh
with only the address changed to a free loopback port.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zenoh

from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import SessionSettings, open_session, zenoh_config
from octscan.config import load_config
from octscan.errors import ConfigError
from octscan.processes import free_loopback_port
from octscan.twin.bridge_sim import BridgeSim

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "zenoh"


def _from_file(name: str, key: str, endpoints: list[str]) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(CONFIGS / name))
    conf.insert_json5(key, json.dumps(endpoints))
    return conf


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.json5")))
def test_every_shipped_zenoh_config_parses_without_multicast(name: str) -> None:
    conf = zenoh_config(SessionSettings(config_file=str(CONFIGS / name)))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_twin_and_backend_meet_through_a_router() -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = zenoh.open(_from_file("router.json5", "listen/endpoints", [endpoint]))
    config = load_config(None, ["twin.time_mode=lockstep"])
    bridge_session = zenoh.open(_from_file("bridge-client.json5", "connect/endpoints", [endpoint]))
    backend_session = zenoh.open(
        _from_file("backend-client.json5", "connect/endpoints", [endpoint])
    )
    bridge = BridgeSim(config, session=bridge_session)
    bridge.start()
    client = BridgeClient(SessionSettings(), session=backend_session, subscribe_images=False)
    try:
        client.wait_for_bridge(15.0)
        state = client.joints.latest()
        assert state is not None
        x0 = np.asarray(state.position)
        seq = client.send_joint_command(x0 + np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
        client.sim_step(0.02, after_command_seq=seq)
        state = client.joints.latest()
        assert state is not None and state.position[2] == pytest.approx(x0[2] + 1.0)
    finally:
        client.close()
        bridge.stop()
        for s in (backend_session, bridge_session, router):
            s.close()


def test_a_missing_zenoh_config_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="bridge.zenoh_config: no such file"):
        open_session(SessionSettings(config_file="/nonexistent/zenoh.json5"))


def test_an_endpoint_in_use_is_a_config_error() -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    first = open_session(SessionSettings(listen=(endpoint,)))
    try:
        with pytest.raises(ConfigError, match="bridge.endpoint"):
            open_session(SessionSettings(listen=(endpoint,)))
    finally:
        first.close()
