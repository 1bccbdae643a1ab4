"""The configuration: one source of defaults, validated, overridable by dotted keys."""

from __future__ import annotations

import pytest

from octscan.config import Config, apply_override, load_config
from octscan.errors import ConfigError
from octscan.scan.scenario import build_scenario


def test_the_models_defaults_are_configs_default_yaml():
    assert Config().model_dump() == load_config().model_dump()


def test_the_papers_parameters_are_the_defaults():
    c = load_config()
    # eta_3 is null: Section V's -0.1 in both perception modes (the contact hysteresis keeps the
    # contact with it).
    eta = build_scenario(c).controller.eta
    assert (eta.no_object_mm, eta.near_mm, eta.contact_mm) == (2.0, 0.2, -0.1)
    images = build_scenario(load_config(None, ["perception.mode=images"])).controller.eta
    assert images.contact_mm == -0.1
    w = c.control.weights
    assert (w.orientation, w.image, w.depth, w.camera, w.regularization) == (1, 1, 1, 1e-5, 1e-6)
    assert c.control.horizon_steps == 5
    assert c.robot.q_min[:3] == [-4.71, -2.1, 0.0] and c.robot.q_max[:3] == [6.28, 2.1, 100.0]
    assert c.robot.dq_max == [0.157, 0.157, 2.0, 2.0, 2.0]
    assert c.oct.perception_depth_mm == 3.0
    assert c.path.kind == "circle" and c.path.radius_mm == 30.0


def test_the_normal_is_normalized_on_load():
    c = load_config(None, ["scene.normal=[0, 0, -3]"])
    assert c.scene.normal == [0.0, 0.0, -1.0]


def test_overrides_nest_and_parse_yaml():
    data: dict = {}
    apply_override(data, "a.b.c=[1, 2.5, true]")
    assert data == {"a": {"b": {"c": [1, 2.5, True]}}}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        apply_override(data, "a.b")


def test_configs_are_frozen():
    c = load_config()
    with pytest.raises(Exception):  # noqa: B017 - pydantic raises its own frozen error
        c.sim.seed = 3  # type: ignore[misc]


def test_the_trusted_hosts_are_the_services_names_unless_configured(make_config):
    from octscan.service.deps import trusted_hosts

    assert trusted_hosts(make_config()) == ["127.0.0.1", "::1", "localhost"]
    assert trusted_hosts(make_config('service.host="0.0.0.0"')) == ["*"]
    assert trusted_hosts(make_config('service.host="ws01.lab"')) == ["ws01.lab"]
    named = make_config('service.allowed_hosts=["ws01.lab", "*.lab"]')
    assert trusted_hosts(named) == ["ws01.lab", "*.lab"]
