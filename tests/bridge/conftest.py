"""Fixtures: a twin bridge and a backend client on a free loopback port, multicast scouting off."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator

import pytest

from octscan.bridge.client import BridgeClient
from octscan.bridge.transport import session_settings
from octscan.config import Config, load_config
from octscan.processes import free_loopback_port
from octscan.twin.bridge_sim import BridgeSim


def make_twin_config(*overrides: str) -> Config:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    return load_config(None, [f"bridge.endpoint={json.dumps(endpoint)}", *overrides])


@pytest.fixture
def twin_config() -> Callable[..., Config]:
    """Config(*overrides) with the bridge on a free loopback port."""
    return make_twin_config


@pytest.fixture
def lockstep() -> Iterator[tuple[BridgeSim, BridgeClient]]:
    """A lock-step twin (in this process, its own zenoh session) and a client connected to it."""
    config = make_twin_config("twin.time_mode=lockstep")
    bridge = BridgeSim(config)
    bridge.start()
    client = BridgeClient(session_settings(config, "backend"), subscribe_images=True)
    try:
        client.wait_for_bridge(10.0)
        yield bridge, client
    finally:
        client.close()  # a second close (a test closed it) is harmless
        bridge.stop()
