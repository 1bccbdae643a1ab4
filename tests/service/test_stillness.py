"""Why the probe does not move, in words: each cause the console names, from one step."""

from __future__ import annotations

import numpy as np

from octscan.controller.stillness import is_still, why_still

Q_MIN = np.array([-4.71, -2.1, 0.0, -30.0, -30.0])
Q_MAX = np.array([6.28, 2.1, 100.0, 30.0, 30.0])
Q_MID = np.array([0.0, 0.5, 50.0, 0.0, 0.0])
STILL = [0.0, 0.0, 0.0, 0.0, 0.0]


def words(dq=STILL, active=(), q=Q_MID, **kw):
    args = {"qp_source": "osqp", "tracking": True, "contact_state": 3, "thresholds_held": False}
    return why_still(dq, list(active), q, Q_MIN, Q_MAX, **(args | kw))


def test_a_step_that_moves_has_no_reason():
    assert words(dq=[0.0, 0.0, 0.01, 0.0, 0.0]) is None
    assert words(dq=[1e-3, 0.0, 0.0, 0.0, 0.0]) is None
    assert not is_still([0, 0, 0, 0, 0.002]) and is_still([5e-5, 0, 5e-4, 0, 0])
    assert is_still([float("nan"), 0, 0, 0, 0])  # a non-finite step moves nothing


def test_a_joint_at_the_end_of_its_range_is_named():
    q = Q_MID.copy()
    q[3] = Q_MIN[3]
    assert words(active=["q_x_min"], q=q) == "joint limit reached: endoscope q_x min"
    # An active step bound with the joint mid-range is not a limit reached.
    assert not (words(active=["q_x_min"]) or "").startswith("joint limit")


def test_the_visibility_rectangle_is_named_by_its_edge():
    assert words(active=["visibility_u_max"]) == (
        "visibility: the probe would leave the rectangle (right edge)"
    )


def test_tracking_without_contact_waits_for_contact():
    assert words(contact_state=2) == "waiting for contact"
    assert words(contact_state=1, tracking=False) != "waiting for contact"


def test_a_held_qp_and_held_thresholds_and_balanced_tasks():
    assert words(qp_source="hold").startswith("holding")
    assert words(thresholds_held=True) == "on target: every threshold held"
    assert words().startswith("the tasks balance")
