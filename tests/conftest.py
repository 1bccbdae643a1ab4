"""Shared fixtures: configs and scenarios built from configs/default.yaml with overrides."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from octscan.config import Config, load_config
from octscan.scan.scenario import Scenario, build_scenario


@pytest.fixture
def make_config() -> Callable[..., Config]:
    def make(*overrides: str) -> Config:
        return load_config(None, list(overrides))

    return make


@pytest.fixture
def make_scenario() -> Callable[..., Scenario]:
    def make(*overrides: str) -> Scenario:
        return build_scenario(load_config(None, list(overrides)))

    return make
