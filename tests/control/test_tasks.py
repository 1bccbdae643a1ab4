"""Each objective term's (M, c) is the Hessian and gradient of the objective it states (eqs 9-17).

A term 1/2 dq'M dq + c'dq stands for f(dq) - f(0) with f the task's squared residual:

- orientation (9)-(10)   f = ((n + J_da dq)'m)^2 / 2,   J_da = [J_d 0_3x3]
- image (11)-(12)        f = ||J dq + (p_k - p_d)||^2 / 2
- contact (15)-(16)      f = (m'J_r dq + eta)^2 / 2
- camera (17)            f = ||t_c0_ck + Delta t||^2 / 2,   Delta t = [0_3x3 E] dq
- regularization         f = ||dq||^2 / 2

checked at random dq, and entry by entry through the polarization identities (exact for a
quadratic): M_ij = f(e_i + e_j) - f(e_i) - f(e_j) + f(0) and c_i = (f(e_i) - f(-e_i)) / 2.
The Jacobians are the model's at random configurations, so their sizes (1e2-1e3 px/rad) are the
controller's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.contact_hysteresis import ContactMemory, contact_eta
from octscan.control.contact_state import ContactState
from octscan.control.controller import Controller, Observation
from octscan.control.limits.actuators import increment_bounds
from octscan.control.limits.visibility import (
    PASSING_TOL_PX,
    passing_steps,
    visibility_rows,
    visibility_step_scale,
)
from octscan.control.qp import QpTerms, Weights, build_qp
from octscan.control.tasks.base import QuadraticTerm
from octscan.control.tasks.camera_displacement import camera_displacement_term
from octscan.control.tasks.contact import contact_term
from octscan.control.tasks.image_position import image_position_term
from octscan.control.tasks.orientation import orientation_term
from octscan.control.tasks.regularization import regularization_term
from octscan.scan.scenario import build_scenario

N_CASES = 40
REL = 1e-10


@pytest.fixture(scope="module")
def scenario():
    return build_scenario(load_config(None, []))


def _unit(v):
    return v / np.linalg.norm(v)


def _cases(scenario):
    """(model at a random q, random unit m, random image error, eta, dq scale) per case."""
    rng = np.random.default_rng(2021)
    r = scenario.config.robot
    q_min, q_max = np.array(r.q_min), np.array(r.q_max)
    q_min[2], q_max[2] = 20.0, 80.0  # keep the lens in front of the camera
    out = []
    for _ in range(N_CASES):
        q = q_min + rng.random(5) * (q_max - q_min)
        model = scenario.model.probe(q)
        assert np.all(np.isfinite(model.J))
        m = _unit(rng.normal(size=3))
        e = rng.normal(scale=80.0, size=2)
        eta = float(rng.choice([2.0, 0.2, -0.1]))
        out.append((model, m, e, eta))
    return out


def _dqs(rng, count=8):
    return [rng.uniform(-1, 1, 5) * DQ_SCALE for _ in range(count)]


DQ_SCALE = np.array([0.157, 0.157, 2.0, 2.0, 2.0])
"""One velocity step per joint: the size of the increments the QP sees."""


def check_term(M, c, f: Callable[[np.ndarray], float], dq_scale=DQ_SCALE):
    """(M, c) against f: symmetric PSD, polarization identities, values at random dq."""
    M = np.asarray(M)
    c = np.asarray(c)
    assert M.shape == (5, 5) and c.shape == (5,)
    np.testing.assert_array_equal(M, M.T)
    eig = np.linalg.eigvalsh(M)
    assert eig.min() >= -1e-12 * max(1.0, eig.max()), f"M not PSD: {eig}"
    f0 = f(np.zeros(5))
    basis = np.diag(dq_scale)
    hess = np.empty((5, 5))
    grad = np.empty(5)
    for i in range(5):
        fi = f(basis[i])
        grad[i] = (fi - f(-basis[i])) / 2
        for j in range(5):
            hess[i, j] = f(basis[i] + basis[j]) - fi - f(basis[j]) + f0
    # In the scaled coordinates dq = D z: Hessian D M D, gradient D c.
    scale = max(1.0, abs(f0), np.abs(hess).max())
    np.testing.assert_allclose(basis @ M @ basis, hess, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(basis @ c, grad, rtol=0, atol=1e-9 * scale)
    rng = np.random.default_rng(7)
    for dq in [rng.uniform(-1, 1, 5) * dq_scale for _ in range(8)]:
        lhs = 0.5 * dq @ M @ dq + c @ dq
        rhs = f(dq) - f0
        assert abs(lhs - rhs) <= REL * max(1.0, abs(f(dq)), abs(f0)), (lhs, rhs)


def test_orientation_term(scenario):
    for model, m, _, _ in _cases(scenario):
        n, J_d = model.n, model.J_d
        J_da = np.hstack([J_d, np.zeros((3, 3))])
        term = orientation_term(n, J_d, m)
        check_term(
            term.M, term.c, lambda dq, n=n, J_da=J_da, m=m: 0.5 * float((n + J_da @ dq) @ m) ** 2
        )
        # Only the bending joints change the probe's direction.
        assert np.all(term.M[2:] == 0) and np.all(term.c[2:] == 0)


def test_image_term(scenario):
    for model, _, e, _ in _cases(scenario):
        J = model.J
        term = image_position_term(J, e)
        check_term(term.M, term.c, lambda dq, J=J, e=e: 0.5 * float(np.sum((J @ dq + e) ** 2)))


def test_contact_term(scenario):
    for model, m, _, eta in _cases(scenario):
        J_r = model.J_r
        term = contact_term(J_r, m, eta)
        check_term(
            term.M, term.c, lambda dq, m=m, J_r=J_r, eta=eta: 0.5 * float(m @ J_r @ dq + eta) ** 2
        )


def test_contact_term_moves_the_probe_against_m_by_eta(scenario):
    # Minimized alone (with the regularization), the probe moves by eta against m: towards the
    # tissue for eta > 0 (m points out of it), away for eta < 0.
    for model, m, _, eta in _cases(scenario)[:10]:
        term = contact_term(model.J_r, m, eta)
        dq = np.linalg.solve(term.M + 1e-9 * np.eye(5), -term.c)
        assert float(m @ model.J_r @ dq) == pytest.approx(-eta, rel=1e-6)


def test_camera_term(scenario):
    rng = np.random.default_rng(3)
    E0 = np.zeros((3, 5))
    E0[0, 3] = E0[1, 4] = 1.0  # Delta t = [0_3x3 E] dq
    for _ in range(N_CASES):
        q_cam = rng.uniform(-30, 30, 2)
        t = np.array([q_cam[0], q_cam[1], 0.0])
        term = camera_displacement_term(q_cam)
        check_term(term.M, term.c, lambda dq, t=t: 0.5 * float(np.sum((t + E0 @ dq) ** 2)))
        assert np.all(term.M[:3] == 0) and np.all(term.c[:3] == 0)


def test_regularization_term():
    term = regularization_term()
    check_term(term.M, term.c, lambda dq: 0.5 * float(dq @ dq))
    assert np.linalg.eigvalsh(term.M).min() == pytest.approx(1.0)


def test_weights_follow_section_iv_h(scenario):
    w = scenario.controller.weights
    assert 0 < w.regularization < w.camera
    assert w.camera <= 1e-3 * min(w.orientation, w.image, w.depth)


def _observation(scenario, q, m, p_d, s_m=None, contact=ContactState.NEAR):
    model = scenario.model.probe(q)
    return Observation(
        model=model,
        n=model.n,
        s_m_px=model.s_ck_px if s_m is None else s_m,
        p_d_px=p_d,
        m=m,
        contact=contact,
    )


def test_qp_objective_is_the_weighted_sum_of_the_task_objectives(scenario):
    # Eq. (6) through the controller: 1/2 dq'M dq + c'dq = sum_j chi_j (f_j(dq) - f_j(0)).
    controller = Controller(scenario.controller)
    w = scenario.controller.weights
    rng = np.random.default_rng(11)
    for model, m, e, _ in _cases(scenario)[:15]:
        contact = ContactState(int(rng.integers(1, 4)))
        obs = _observation(scenario, model.q, m, model.s_ck_px - e, contact=contact)
        problem, eta = controller.build(obs)
        # A fresh controller: the contact hysteresis has no memory (a first contact holds).
        p = scenario.controller
        assert eta == contact_eta(p.eta, p.contact_hysteresis, ContactMemory(), contact)[0]
        J_da = np.hstack([model.J_d, np.zeros((3, 3))])
        t = np.array([model.q[3], model.q[4], 0.0])

        def f(dq, model=model, m=m, e=e, eta=eta, J_da=J_da, t=t):
            dt = np.array([dq[3], dq[4], 0.0])
            return (
                w.orientation * 0.5 * float((model.n + J_da @ dq) @ m) ** 2
                + w.image * 0.5 * float(np.sum((model.J @ dq + e) ** 2))
                + w.depth * 0.5 * float(m @ model.J_r @ dq + eta) ** 2
                + w.camera * 0.5 * float(np.sum((t + dt) ** 2))
                + w.regularization * 0.5 * float(dq @ dq)
            )

        check_term(problem.M, problem.c, f)
        # The regularization makes M positive definite (Section IV-A): one optimum.
        assert np.linalg.eigvalsh(problem.M).min() >= 0.5 * w.regularization


def test_visibility_holds_where_the_command_puts_the_probe_as_well():
    """A robot behind its commands: the probe measured at u = 590 px, the commanded q puts it
    at 598 px (2 px from the right edge at 600): the step may take the command's point to the
    edge within N steps, not the measured one's."""
    J = np.array([[30.0, 0.0, 0.0], [0.0, 30.0, 0.0]])
    rect, N = (40.0, 40.0, 600.0, 440.0), 5.0
    measured, commanded = np.array([590.0, 240.0]), np.array([598.0, 240.0])
    alone = visibility_rows(J, measured, rect, N)
    both = visibility_rows(J, measured, rect, N, commanded)
    assert alone.upper_px[0] == pytest.approx(10.0 / N)
    assert both.upper_px[0] == pytest.approx(2.0 / N)  # the command's, the tighter
    assert both.lower_px[0] == pytest.approx((40.0 - 590.0) / N)  # the measured, the tighter
    # A command already past the edge: the bound widened to 0, never further out.
    past = visibility_rows(J, measured, rect, N, np.array([603.0, 240.0]))
    assert past.upper_px[0] == 0.0


def test_a_step_is_scaled_back_until_no_configuration_on_its_way_leaves_the_rectangle():
    """The joints arrive one after another: the corners of the step's box are checked, not only
    its end. Here the end is inside, the corner with only the first joint moved is 3 px past the
    right edge: the step is halved until that corner is within PASSING_TOL_PX."""
    rect = (40.0, 40.0, 600.0, 440.0)
    start = np.array([597.0, 240.0])
    J = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, 0.0]])  # px per unit of alpha, beta, d
    dq = np.array([6.0, 6.0, 0.0, 0.0, 0.0])

    def points_at(corners):
        return lambda s: [start + J @ (s * c[:3]) for c in corners]

    corners = passing_steps(dq)
    assert len(corners) == 3 and np.allclose(corners[-1], [6.0, 6.0, 0.0, 0.0, 0.0])
    assert visibility_step_scale(points_at([dq]), start, rect) == 1.0  # the end alone: stays
    scale = visibility_step_scale(points_at(corners), start, rect)
    # The first joint alone: 597 + 6 s <= 600 + 0.5.
    assert scale == pytest.approx((3.0 + PASSING_TOL_PX) / 6.0, abs=1e-3)
    assert scale * 6.0 <= 3.0 + PASSING_TOL_PX
    # Already past the edge: no further out, never "back in by force".
    outside = np.array([602.0, 240.0])
    push_out = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    assert visibility_step_scale(lambda s: [outside + J @ (s * push_out[:3])], outside, rect) == 0.0


def test_visibility_rows(scenario):
    rng = np.random.default_rng(5)
    rect = scenario.controller.visibility_rect_px
    N = scenario.controller.horizon_steps
    for model, _, _, _ in _cases(scenario)[:20]:
        s_m = model.s_ck_px + rng.normal(scale=5.0, size=2)
        rows = visibility_rows(model.J_m_ins, s_m, rect, N)
        # The camera columns are zero; the instrument columns are J_m,ins (eq. 18).
        np.testing.assert_array_equal(rows.A_c[:, 3:], np.zeros((2, 2)))
        np.testing.assert_array_equal(rows.A_c[:, :3], model.J_m_ins)
        # Eq. (20), widened to include 0 when s_m is already outside: never further out.
        lower = np.minimum((np.array(rect[:2]) - s_m) / N, 0.0)
        upper = np.maximum((np.array(rect[2:]) - s_m) / N, 0.0)
        np.testing.assert_allclose(rows.lower_px, lower, rtol=1e-15)
        np.testing.assert_allclose(rows.upper_px, upper, rtol=1e-15)
        if not (np.all(np.array(rect[:2]) <= s_m) and np.all(s_m <= np.array(rect[2:]))):
            assert np.all(rows.lower_px <= 0.0) and np.all(rows.upper_px >= 0.0)
            continue
        # Meaning of (20): repeating the step N times keeps the predicted s_m in the rectangle.
        for dq in _dqs(rng):
            a = rows.A_c @ dq
            inside = np.all(rows.lower_px <= a) and np.all(a <= rows.upper_px)
            s_pred = s_m + N * (model.J_m_ins @ dq[:3])
            in_rect = np.all(np.array(rect[:2]) <= s_pred) and np.all(s_pred <= np.array(rect[2:]))
            margin = np.min(np.abs(np.r_[s_pred - rect[:2], s_pred - rect[2:]]))
            assert inside == in_rect or margin < 1e-9  # the two differ only by round-off


def test_camera_motion_does_not_move_the_probe_in_the_current_image(scenario):
    # Why A_c's camera columns are zero: the instrument rides with the camera (Section IV-F).
    rng = np.random.default_rng(9)
    for model, _, _, _ in _cases(scenario)[:20]:
        q2 = model.q + np.r_[0.0, 0.0, 0.0, rng.uniform(-5, 5, 2)]
        moved = scenario.model.probe(q2)
        np.testing.assert_allclose(moved.s_ck_px, model.s_ck_px, rtol=0, atol=1e-9)
        np.testing.assert_allclose(moved.J_m_ins, model.J_m_ins, rtol=0, atol=1e-12)
        # ...whereas in the virtual image F_c0 (the image task) it does move.
        assert np.abs(model.J[:, 3:]).max() > 0.1


def test_controller_assembles_rows_and_bounds(scenario):
    controller = Controller(scenario.controller)
    lim = scenario.controller.limits
    rect = np.array(scenario.controller.visibility_rect_px)
    N = scenario.controller.horizon_steps
    for model, m, e, _ in _cases(scenario)[:10]:
        s_m = model.s_ck_px + 3.0
        obs = _observation(scenario, model.q, m, s_m - e, s_m=s_m)
        problem, _ = controller.build(obs)
        assert problem.A.shape == (7, 5)
        np.testing.assert_array_equal(problem.A[:2, :3], model.J_m_ins)
        np.testing.assert_array_equal(problem.A[:2, 3:], 0.0)
        np.testing.assert_array_equal(problem.A[2:], np.eye(5))
        np.testing.assert_allclose(problem.l[:2], np.minimum((rect[:2] - s_m) / N, 0), rtol=1e-15)
        np.testing.assert_allclose(problem.u[:2], np.maximum((rect[2:] - s_m) / N, 0), rtol=1e-15)
        lo, up = increment_bounds(model.q, lim.q_min, lim.q_max, lim.dq_min, lim.dq_max)
        np.testing.assert_array_equal(problem.box_lower, lo)
        np.testing.assert_array_equal(problem.box_upper, up)


def test_the_actuator_bounds_hold_the_command_not_the_estimate(scenario):
    # Algorithm 1, line 12 adds the increment to the commanded q: eq. (18) must keep that one
    # in range. In images mode the model's q is the registered estimate, which stays below a
    # limit the servo clamped; bounded around it, the command wound up past the limit
    # (d commanded to 100.6 mm with d_max = 58 mm).
    controller = Controller(scenario.controller)
    lim = scenario.controller.limits
    model, m, e, _ = _cases(scenario)[0]
    estimate = _observation(scenario, model.q, m, model.s_ck_px - e)
    at_limit = model.q.copy()
    at_limit[2] = lim.q_max[2]  # insertion d commanded to its maximum, the estimate below it
    assert model.q[2] < lim.q_max[2] - 1.0
    problem, _ = controller.build(replace(estimate, q_command=at_limit))
    assert problem.box_upper[2] == 0.0  # no further insertion
    lo, up = increment_bounds(at_limit, lim.q_min, lim.q_max, lim.dq_min, lim.dq_max)
    np.testing.assert_array_equal(problem.box_lower, lo)
    np.testing.assert_array_equal(problem.box_upper, up)
    # Without a command (model mode) the bounds are the model's q's, as before.
    problem, _ = controller.build(estimate)
    assert problem.box_upper[2] > 0.0


def test_build_qp_sums_weighted_terms():
    rng = np.random.default_rng(13)

    def rand_term():
        g = rng.normal(size=(3, 5))
        return QuadraticTerm(M=g.T @ g, c=rng.normal(size=5))

    parts = [rand_term() for _ in range(5)]
    terms = QpTerms(*parts)
    w = Weights(2.0, 3.0, 5.0, 7e-5, 1.1e-6)
    vis = visibility_rows(rng.normal(size=(2, 3)), np.array([100.0, 200.0]), (0, 0, 640, 480), 5.0)
    p = build_qp(terms, w, vis, -np.ones(5), np.ones(5))
    chis = (w.orientation, w.image, w.depth, w.camera, w.regularization)
    M = sum(x * t.M for x, t in zip(chis, parts, strict=True))
    c = sum(x * t.c for x, t in zip(chis, parts, strict=True))
    np.testing.assert_allclose(p.M, M, rtol=1e-14)
    np.testing.assert_allclose(p.c, c, rtol=1e-14)
