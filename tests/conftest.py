"""Shared fixtures: configs and scenarios built from configs/default.yaml with overrides."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from octscan.config import Config, load_config
from octscan.scan.scenario import Scenario, build_scenario

PAPER_STEPS = "path.bscan_spacing_mm=1.0"
"""The paper's setup (Section V): one tracking step, one B-scan, per desired point 1 mm apart.
``make_scenario`` starts from it (a test's own overrides come after it): its scans take the
paper's ~300 steps on the circle, not the ~2200 of the default 0.1 mm B-scan spacing. Tests of
that spacing set their own (tests/sim/test_bscan_spacing.py)."""


@pytest.fixture
def make_config() -> Callable[..., Config]:
    def make(*overrides: str) -> Config:
        return load_config(None, list(overrides))

    return make


@pytest.fixture
def make_scenario() -> Callable[..., Scenario]:
    def make(*overrides: str) -> Scenario:
        return build_scenario(load_config(None, [PAPER_STEPS, *overrides]))

    return make


# -- the end of the run ---------------------------------------------------------------------------
_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    """End the process once everything is reported, whatever threads a failed test left.

    A test that fails before its clean-up can leave a zenoh session open; zenoh-python delivers
    its messages on non-daemon threads, and the interpreter then waits for them at exit forever
    (a fresh clone's test command hung after reporting "2 failed"). The run's result is known
    and written here: the leftover threads are named on stderr, and the process ends with it.
    """
    import os
    import sys
    import threading

    if not _EXIT_STATUS:
        return
    alive = [t.name for t in threading.enumerate()
             if t is not threading.main_thread() and not t.daemon and t.is_alive()]  # fmt: skip
    if alive:
        print(f"\ntests/conftest.py: {len(alive)} non-daemon thread(s) still running at the "
              f"end ({', '.join(sorted(set(alive))[:8])}): ending the process without them",
              file=sys.stderr)  # fmt: skip
    sys.stdout.flush()
    sys.stderr.flush()
    if alive:
        os._exit(_EXIT_STATUS[-1])
