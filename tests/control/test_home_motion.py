"""The way home: off the tissue along m first, then to q_initial, never faster than dq_max."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.home_motion import HomeMotion, lift_configuration, step_towards
from octscan.scan.scenario import build_scenario

STUCK_Q = np.array([-2.2, 1.6, 71.0, -30.0, 12.0])
"""A configuration a stalled scan may leave: bent, pushed out, the camera at its limit."""


def test_each_step_stays_on_the_line_within_the_per_step_bound() -> None:
    dq_max = np.array([0.157, 0.157, 2.0, 2.0, 2.0])
    q, target = np.zeros(5), np.array([1.0, -0.3, 10.0, -3.0, 0.5])
    nxt = step_towards(q, target, dq_max)
    assert np.all(np.abs(nxt - q) <= dq_max + 1e-12)
    assert np.max(np.abs(nxt - q) / dq_max) == pytest.approx(1.0)  # the slowest joint at its bound
    direction = (target - q) / np.linalg.norm(target - q)
    assert np.allclose((nxt - q) / np.linalg.norm(nxt - q), direction)
    near = target - 0.1 * dq_max
    assert np.array_equal(step_towards(near, target, dq_max), target)  # the last step lands on it


def test_home_lifts_the_lens_along_m_then_returns_to_q_initial() -> None:
    sc = build_scenario(load_config(None))
    limits = sc.controller.limits
    m = sc.plane.m
    lift_mm = sc.config.control.home_lift_mm
    q_lift = lift_configuration(STUCK_Q, sc.model.probe(STUCK_Q).J_ins, m, lift_mm,
                                limits.q_min, limits.q_max)  # fmt: skip
    # The camera stays; the lens moves ~lift_mm along m, little across it (one linear step on
    # J_ins at the start: 0.5 mm across for 3 mm along, from this bent pose).
    assert np.array_equal(q_lift[3:], STUCK_Q[3:])
    moved = sc.model.probe(q_lift).t_c0_oct - sc.model.probe(STUCK_Q).t_c0_oct
    assert float(moved @ m) == pytest.approx(lift_mm, rel=0.1)
    assert np.linalg.norm(moved - (moved @ m) * m) < 0.25 * lift_mm
    motion = HomeMotion(STUCK_Q, q_lift, sc.q_initial, limits.dq_max)
    expected = motion.steps_left()
    path = [STUCK_Q]
    legs = []
    while (q := motion.next()) is not None:
        path.append(q)
        legs.append(motion.leg)
    steps = np.diff(np.array(path), axis=0)
    assert len(steps) == expected
    assert np.all(np.abs(steps) <= limits.dq_max + 1e-12)
    assert np.array_equal(path[-1], sc.q_initial)
    # The lift first, to q_lift exactly, then the return.
    first_return = legs.index(1)
    assert np.array_equal(path[first_return], q_lift)
    assert legs == sorted(legs)
    assert motion.arrived and motion.next() is None and motion.steps_left() == 0
