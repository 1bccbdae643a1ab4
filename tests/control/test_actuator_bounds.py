"""Actuator constraints, eq. (8): the per-step increment keeps every joint within its range.

The paper writes Delta q_l = min(q_v,min, q_min - q). Near the lower limit q_min - q is a small
negative number and q_v,min = -dq_max a more negative one, so the min picks the velocity limit
and the step may carry the joint below q_min; far from it the min picks q_min - q and breaks the
velocity limit instead. The right lower bound is the intersection's, max(dq_min, q_min - q);
symmetrically Delta q_u = min(dq_max, q_max - q).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from octscan.config import load_config
from octscan.control.limits.actuators import increment_bounds

_R = load_config(None, []).robot
Q_MIN = np.array(_R.q_min)
Q_MAX = np.array(_R.q_max)
DQ_MAX = np.array(_R.dq_max)
DQ_MIN = -DQ_MAX


def bounds(q):
    return increment_bounds(np.asarray(q, dtype=float), Q_MIN, Q_MAX, DQ_MIN, DQ_MAX)


def paper_lower(q):
    """Delta q_l as printed in the paper (eq. 8)."""
    return np.minimum(DQ_MIN, Q_MIN - q)


def test_config_matches_section_v():
    assert DQ_MAX[0] == pytest.approx(0.157) and DQ_MIN[0] == pytest.approx(-0.157)


def test_near_lower_limit_the_range_wins():
    q = (Q_MIN + Q_MAX) / 2
    q[0] = Q_MIN[0] + 0.05
    lower, upper = bounds(q)
    assert lower[0] == pytest.approx(-0.05, abs=1e-12)
    assert upper[0] == pytest.approx(0.157, abs=1e-12)
    # The paper's min would allow -0.157 and leave the range by 0.107 rad.
    assert paper_lower(q)[0] == pytest.approx(-0.157)
    assert q[0] + paper_lower(q)[0] < Q_MIN[0] - 0.1
    assert q[0] + lower[0] >= Q_MIN[0] - 1e-12


def test_near_upper_limit_the_range_wins():
    q = (Q_MIN + Q_MAX) / 2
    q[2] = Q_MAX[2] - 0.5  # insertion d, dq_max = 2 mm
    q[1] = Q_MAX[1] - 0.01
    lower, upper = bounds(q)
    assert upper[2] == pytest.approx(0.5, abs=1e-12)
    assert upper[1] == pytest.approx(0.01, abs=1e-12)
    assert lower[2] == pytest.approx(-2.0) and lower[1] == pytest.approx(-0.157)
    assert np.all(q + upper <= Q_MAX + 1e-12)


def test_in_the_middle_the_velocity_limit_wins():
    q = (Q_MIN + Q_MAX) / 2
    lower, upper = bounds(q)
    np.testing.assert_array_equal(lower, DQ_MIN)
    np.testing.assert_array_equal(upper, DQ_MAX)
    # Here the paper's min picks q_min - q instead, e.g. -50 mm of insertion in one step.
    assert paper_lower(q)[2] == pytest.approx(-50.0)


def test_at_the_limits_holding_still_is_the_only_way_out_of_range():
    lower, upper = bounds(Q_MIN)
    np.testing.assert_array_equal(lower, np.zeros(5))
    np.testing.assert_array_equal(upper, DQ_MAX)
    lower, upper = bounds(Q_MAX)
    np.testing.assert_array_equal(lower, DQ_MIN)
    np.testing.assert_array_equal(upper, np.zeros(5))


def test_outside_the_range_zero_stays_feasible_and_the_way_back_is_open():
    # A joint pushed past its limit: Delta q = 0 is allowed, moving back at most at dq_max,
    # moving further out is not.
    q = (Q_MIN + Q_MAX) / 2
    q[0] = Q_MIN[0] - 1.0
    q[3] = Q_MAX[3] + 0.5
    lower, upper = bounds(q)
    assert lower[0] == 0.0 and upper[0] == pytest.approx(DQ_MAX[0])
    assert upper[3] == 0.0 and lower[3] == pytest.approx(DQ_MIN[3])


def _q_within_limits():
    # Each joint anywhere in its range, or within one velocity step of either limit (where the
    # position bound is the one that binds).
    def joint(i):
        lo, hi, step = float(Q_MIN[i]), float(Q_MAX[i]), float(DQ_MAX[i])
        return st.one_of(
            st.floats(lo, hi),
            st.floats(lo, lo + step),
            st.floats(hi - step, hi),
            st.sampled_from([lo, hi]),
        )

    return st.tuples(*(joint(i) for i in range(5))).map(np.array)


ULP = 4 * np.spacing(np.maximum(np.abs(Q_MIN), np.abs(Q_MAX)))
"""q + (q_max - q) can round one ulp past q_max; a few ulps are the honest tolerance."""


@settings(max_examples=400, deadline=None)
@given(_q_within_limits())
def test_random_q_within_limits(q):
    lower, upper = bounds(q)
    assert np.all(lower <= 0.0) and np.all(upper >= 0.0), "Delta q = 0 must be feasible"
    assert np.all(q + lower >= Q_MIN - ULP) and np.all(q + upper <= Q_MAX + ULP)
    assert np.all(np.abs(lower) <= DQ_MAX) and np.all(np.abs(upper) <= DQ_MAX)
    # Exactly the intersection of [q_min - q, q_max - q] and [dq_min, dq_max].
    np.testing.assert_array_equal(lower, np.maximum(DQ_MIN, Q_MIN - q))
    np.testing.assert_array_equal(upper, np.minimum(DQ_MAX, Q_MAX - q))
    # Whenever the paper's lower bound differs from ours it is looser, and the increment it
    # admits breaks one of the two limits: the range (near q_min) or the velocity (elsewhere).
    paper = paper_lower(q)
    assert np.all(paper <= lower)
    differs = lower - paper > 2 * ULP
    assert np.all((q + paper < Q_MIN - ULP) | (paper < DQ_MIN - ULP) | ~differs)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=5, max_size=5),
    st.lists(st.floats(0.1, 20), min_size=5, max_size=5),
    st.lists(st.floats(1e-3, 5), min_size=5, max_size=5),
    st.lists(st.floats(0, 1), min_size=5, max_size=5),
)
def test_random_limits(q_min, width, dq_max, frac):
    q_min = np.array(q_min)
    q_max = q_min + np.array(width)
    dq = np.array(dq_max)
    q = q_min + np.array(frac) * (q_max - q_min)
    lower, upper = increment_bounds(q, q_min, q_max, -dq, dq)
    assert np.all(lower <= 0.0) and np.all(upper >= 0.0)
    assert np.all(lower >= -dq) and np.all(upper <= dq)
    # Every increment in the box keeps the joint in range (up to the rounding of q + dq).
    ulp = 4 * np.spacing(np.maximum(np.abs(q_min), np.abs(q_max)))
    assert np.all(q + lower >= q_min - ulp) and np.all(q + upper <= q_max + ulp)
