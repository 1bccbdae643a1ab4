"""Smooth motion (issue 16): the filter on the tissue normal and the damping of Delta q changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.control.limits.visibility import VisibilityRows
from octscan.control.normal_filter import filter_normal
from octscan.control.qp import QpTerms, Weights, build_qp
from octscan.control.tasks.base import QuadraticTerm
from octscan.control.tasks.smoothing import smoothing_term
from octscan.world.disturbance import perturb_in_cone

DQ_MAX = np.array([0.157, 0.157, 2.0, 2.0, 2.0])


def test_smoothing_term_is_psd_with_its_minimum_at_the_previous_increment():
    dq_prev = np.array([0.05, -0.1, 1.5, -2.0, 0.3])
    term = smoothing_term(dq_prev, DQ_MAX)
    assert np.all(np.linalg.eigvalsh(term.M) > 0)
    np.testing.assert_allclose(term.M, np.diag(1.0 / DQ_MAX**2))
    np.testing.assert_allclose(term.c, -term.M @ dq_prev)
    # 1/2 x'Mx + c'x = 1/2 ||W (x - dq_prev)||^2 - const: its minimum is dq_prev.
    np.testing.assert_allclose(np.linalg.solve(term.M, -term.c), dq_prev)
    # One step bound's worth of change costs 1/2 on every joint (the scaling by Delta q_u).
    for j in range(5):
        x = dq_prev.copy()
        x[j] += DQ_MAX[j]
        cost = (
            0.5 * x @ term.M @ x
            + term.c @ x
            - (0.5 * dq_prev @ term.M @ dq_prev + term.c @ dq_prev)
        )
        assert cost == pytest.approx(0.5)


def test_smoothing_term_refuses_bad_scales():
    with pytest.raises(ValueError, match="dq_scale"):
        smoothing_term(np.zeros(5), np.array([1.0, 1.0, 0.0, 1.0, 1.0]))


def _free_box() -> VisibilityRows:
    return VisibilityRows(
        A_c=np.zeros((2, 5)),
        lower_px=np.full(2, -np.inf),
        upper_px=np.full(2, np.inf),
    )


def test_smoothing_picks_in_the_tasks_null_space_the_motion_closest_to_the_last_one():
    # A primary task that fixes d + q_x only: a one-parameter family of exact solutions. The
    # regularization alone picks the smallest; with the damping the one nearest Delta q_k-1.
    g = np.array([0.0, 0.0, 1.0, 1.0, 0.0])
    task = QuadraticTerm(M=np.outer(g, g), c=-g * 1.0)  # min (d + q_x - 1)^2
    zero = QuadraticTerm(M=np.zeros((5, 5)), c=np.zeros(5))
    reg = QuadraticTerm(M=np.eye(5), c=np.zeros(5))
    dq_prev = np.array([0.0, 0.0, 2.0, -1.0, 0.0])
    solve = lambda p: np.linalg.solve(p.M, -p.c)  # noqa: E731 - unconstrained optimum
    box = (-np.full(5, 10.0), np.full(5, 10.0))
    plain = build_qp(QpTerms(task, zero, zero, zero, reg), Weights(), _free_box(), *box)
    damped_terms = QpTerms(task, zero, zero, zero, reg, smoothing=smoothing_term(dq_prev, DQ_MAX))
    damped = build_qp(damped_terms, Weights(smoothing=1e-3), _free_box(), *box)
    x0, x1 = solve(plain), solve(damped)
    assert x0[2] + x0[3] == pytest.approx(1.0, abs=1e-4)
    assert x1[2] + x1[3] == pytest.approx(1.0, abs=1e-3)  # the task still holds
    assert x0[2] == pytest.approx(0.5, abs=1e-3)  # the smallest: split evenly
    assert x1[2] == pytest.approx(2.0, abs=1e-2)  # the nearest to (2, -1)
    # Weight 0 leaves the term out: eq. (6) as the paper writes it.
    same = build_qp(damped_terms, Weights(), _free_box(), *box)
    np.testing.assert_allclose(same.M, plain.M)


def test_the_filter_with_gain_1_is_the_estimate_as_it_comes():
    m = np.array([0.0, 0.6, -0.8])
    prev = np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(filter_normal(prev, m, 1.0, step=50), m)


def test_the_filter_averages_its_first_estimates_then_weights_by_its_gain():
    a, b = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    first = filter_normal(None, a, 0.01, step=0)
    np.testing.assert_allclose(first, a)
    second = filter_normal(first, b, 0.01, step=1)  # gain 1/2: the mean of the two
    np.testing.assert_allclose(second, np.array([1.0, 1.0, 0.0]) / math.sqrt(2))
    late = filter_normal(a, b, 0.01, step=500)  # gain 0.01
    assert late[1] / late[0] == pytest.approx(0.01 / 0.99)
    assert np.linalg.norm(late) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="gain"):
        filter_normal(a, b, 0.0, step=0)


def test_the_filter_takes_most_of_a_84_degree_disturbance_out_of_m():
    rng = np.random.default_rng(3)
    m = np.array([-0.5, 0.0, -0.866025])
    m /= np.linalg.norm(m)
    raw, filtered, m_f = [], [], None
    for k in range(400):
        draw = perturb_in_cone(m, math.radians(84.0), rng)
        m_f = filter_normal(m_f, draw, 0.01, step=k)
        if k >= 30:
            raw.append(math.degrees(math.acos(min(1.0, float(draw @ m)))))
            filtered.append(math.degrees(math.acos(min(1.0, float(m_f @ m)))))
    assert np.mean(raw) > 15.0
    assert np.mean(filtered) < 0.2 * np.mean(raw)
