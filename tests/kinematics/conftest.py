"""Shared fixtures for the kinematics tests: the default scenario and finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from octscan.config import load_config
from octscan.scan.scenario import Scenario, build_scenario

N_RANDOM = 256
"""Random configurations per Jacobian check (the brief asks for >= 200)."""


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return build_scenario(load_config())


@pytest.fixture(scope="session")
def model(scenario):
    return scenario.model


@pytest.fixture(scope="session")
def camera(scenario):
    return scenario.camera


@pytest.fixture(scope="session")
def mapping(scenario):
    return scenario.mapping


@pytest.fixture(scope="session")
def q_limits(scenario) -> tuple[np.ndarray, np.ndarray]:
    r = scenario.config.robot
    return np.array(r.q_min, dtype=float), np.array(r.q_max, dtype=float)


@pytest.fixture(scope="session")
def random_q(q_limits) -> np.ndarray:
    """N_RANDOM configurations drawn uniformly within the joint limits, seeded."""
    lo, hi = q_limits
    return np.random.default_rng(20210401).uniform(lo, hi, size=(N_RANDOM, 5))


def _central_fd(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6
) -> np.ndarray:
    """Central finite-difference Jacobian of f at x, shape (len(f(x)), len(x))."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2.0 * h))
    return np.column_stack(cols)


def _rel_err(J: np.ndarray, J_ref: np.ndarray) -> float:
    """||J - J_ref||_F / ||J||_F."""
    return float(np.linalg.norm(J - J_ref) / np.linalg.norm(J))


@pytest.fixture(scope="session")
def fd():
    return _central_fd


@pytest.fixture(scope="session")
def rel_err():
    return _rel_err
