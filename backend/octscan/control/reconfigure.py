"""Lift and reconfigure: the way past a visibility edge that eq. (20) holds the probe at.

Where the visibility rectangle (Section IV-F, eq. 20) cuts the path, the one-step QP of eq. (6)
holds the probe at the edge: orientation and contact held, the instrument's three joints have no
image motion left that stays inside, and the image task pans the camera until a joint limit
stops it (docs/interpretations.md, "Lift and reconfigure"). The points behind the edge are
often reachable with the lens inside, but on another branch of the inverse kinematics (alpha of
the other sign, the camera elsewhere): a reconfiguration no single step makes.

This module plans that reconfiguration:

1. :func:`solve_point_ik`: the configuration q with the lens on a path point, the probe
   perpendicular to the tissue (n . m = 0, eq. 11's task met), the lens inside the rectangle in
   the current image (eq. 19 with N = 1) and q in [q_min, q_max], of least camera travel |q_c|
   (the camera moves the image, Remark 1), by SLSQP from a few starts: the current q, the same
   with alpha mirrored (the other branch), and the instrument straight;
2. :func:`plan_motion`: the joint-space waypoints from the current q: the lift of ``lift_mm``
   along m (:func:`octscan.control.home_motion.lift_configuration`), to the target lifted, down
   to the target; if that straight line would carry the lens out of the rectangle or into the
   tissue, a detour that straightens the bending beta first (a straight instrument sits near
   the channel's axis, inside the image) and bends it again at the target. Every step moves each
   joint by at most dq_max (eq. 8's bound) and keeps q in range; every step's lens is checked
   inside the rectangle (the camera columns of eq. 20 are zero: the lens's image position does
   not depend on q_c) and above the tissue.

The motion is a list of commanded q, one per control period, which the scan stepper plays
instead of the QP (Algorithm 1 then resumes at the target point).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from octscan.kinematics.robot import ProbeKinematics, RobotModel
from octscan.types import FloatArray

IK_TOL = 1e-3
"""Residual accepted from SLSQP: [mm] on the lens position, on n . m, [px] inside the rectangle."""
IK_MAX_ITER = 200


class SearchBudget:
    """The SLSQP iterations one search may still spend (a count: the same on any machine).

    Every SLSQP run of a search (:func:`solve_point_ik`'s starts, :func:`project_lifted`'s
    projections) takes at most what is left, and at most :data:`IK_MAX_ITER`; once it is spent
    the search tries nothing more. ``limit`` None: unbounded.
    """

    def __init__(self, limit: int | None = None) -> None:
        self.limit = limit
        self.spent = 0

    @property
    def exhausted(self) -> bool:
        return self.limit is not None and self.spent >= self.limit

    def maxiter(self) -> int:
        """The iterations the next SLSQP run may take."""
        if self.limit is None:
            return IK_MAX_ITER
        return max(1, min(IK_MAX_ITER, self.limit - self.spent))

    def take(self, iterations: int) -> None:
        self.spent += max(1, int(iterations))


@dataclass(frozen=True)
class Reconfiguration:
    """A planned lift-and-reconfigure: the commanded q of each step and what it aims at."""

    q_steps: tuple[FloatArray, ...]
    """The commanded q of each control step, the last one the target (lens on the point)."""
    q_target: FloatArray
    target_mm: FloatArray
    """The path point (lens axis, F_c0) the target puts the lens on [mm]."""
    plan_time_s: float
    search_iterations: int = 0
    """SLSQP iterations the search spent (:class:`SearchBudget`), the failed candidates' too."""


def shrink_rect(rect_px: Sequence[float], margin_px: float) -> tuple[float, float, float, float]:
    """The rectangle (u0, v0, u1, v1) with each side moved ``margin_px`` inwards [px]."""
    u0, v0, u1, v1 = (float(x) for x in rect_px)
    return (u0 + margin_px, v0 + margin_px, u1 - margin_px, v1 - margin_px)


class _ProbeMemo:
    """``model.probe`` of the last q asked for.

    SLSQP evaluates the objective, each constraint and each Jacobian at the same iterate, each
    of which would compute the kinematics anew (the same numbers: the memo changes no result,
    only the cost).
    """

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        self._key = b""
        self._probe: ProbeKinematics | None = None

    def __call__(self, q: FloatArray) -> ProbeKinematics:
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        if self._probe is None or key != self._key:
            self._key, self._probe = key, self.model.probe(q.copy())
        return self._probe


def _inside_margins(s_px: FloatArray, rect_px: Sequence[float]) -> FloatArray:
    """>= 0 for each side of the rectangle the image point is inside of [px]."""
    u0, v0, u1, v1 = rect_px
    return np.array([s_px[0] - u0, u1 - s_px[0], s_px[1] - v0, v1 - s_px[1]])


def solve_point_ik(
    model: RobotModel,
    point_mm: FloatArray,
    m: FloatArray,
    rect_px: Sequence[float],
    q_min: FloatArray,
    q_max: FloatArray,
    starts: Sequence[FloatArray],
    margin_px: float = 2.0,
    budget: SearchBudget | None = None,
) -> FloatArray | None:
    """The least-camera-travel q with the lens on ``point_mm``, n . m = 0, the lens inside.

    ``margin_px``: how far inside the rectangle the lens is put (so that Algorithm 1, resuming
    there, has room under eq. 20). None when no start converges to a feasible q. ``budget``:
    the SLSQP iterations left to the search (the starts after it is spent are not tried).
    """
    budget = SearchBudget() if budget is None else budget
    point = np.asarray(point_mm, dtype=float)
    m = np.asarray(m, dtype=float)
    inner = (rect_px[0] + margin_px, rect_px[1] + margin_px,
             rect_px[2] - margin_px, rect_px[3] - margin_px)  # fmt: skip
    sides = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    at = _ProbeMemo(model)
    cons = [
        {"type": "eq", "fun": lambda q: at(q).t_c0_oct - point, "jac": lambda q: at(q).J_r},
        {"type": "eq", "fun": lambda q: np.array([at(q).n @ m]),
         "jac": lambda q: np.concatenate([m @ at(q).J_d, np.zeros(3)])[None, :]},
        {"type": "ineq", "fun": lambda q: _inside_margins(at(q).s_ck_px, inner),
         "jac": lambda q: np.hstack([sides @ at(q).J_m_ins, np.zeros((4, 2))])},
    ]  # fmt: skip
    bounds = list(zip(q_min, q_max, strict=True))
    best: FloatArray | None = None
    best_cost = np.inf
    for start in starts:
        if budget.exhausted:
            break
        x0 = np.clip(np.asarray(start, dtype=float), q_min, q_max)
        r = minimize(
            lambda q: q[3] ** 2 + q[4] ** 2,
            x0,
            jac=lambda q: np.array([0.0, 0.0, 0.0, 2.0 * q[3], 2.0 * q[4]]),
            bounds=bounds,
            constraints=cons,
            method="SLSQP",
            options={"maxiter": budget.maxiter()},
        )
        budget.take(r.nit)
        q = np.clip(r.x, q_min, q_max)
        probe = model.probe(q)
        feasible = (
            np.abs(probe.t_c0_oct - point).max() < IK_TOL
            and abs(float(probe.n @ m)) < IK_TOL
            and _inside_margins(probe.s_ck_px, rect_px).min() >= 0.0
        )
        cost = float(q[3] ** 2 + q[4] ** 2)
        if feasible and cost < best_cost:
            best, best_cost = q, cost
    return best


ROLL_GRID_RAD = (-1.0, -0.5, 0.5, 1.0)
"""The alpha of the grid of SLSQP starts (both branches of the bent instrument)."""


def ik_starts(q: FloatArray, q_initial: FloatArray, q_max: FloatArray) -> list[FloatArray]:
    """SLSQP starts for :func:`solve_point_ik`.

    q and q with alpha mirrored (the other branch), each also with q_c = 0; q_initial; and a
    grid over alpha (:data:`ROLL_GRID_RAD`) with the instrument bent to 0.85 beta_max at 0.78
    d_max, the camera at 0 (a bent instrument reaching down to the tissue).
    """
    q = np.asarray(q, dtype=float)
    mirrored = q.copy()
    mirrored[0] = -q[0]
    starts = [q, mirrored]
    for start in (q, mirrored):
        centred = start.copy()
        centred[3:] = 0.0
        starts.append(centred)
    starts.append(np.asarray(q_initial, dtype=float))
    for alpha in ROLL_GRID_RAD:
        starts.append(np.array([alpha, 0.85 * q_max[1], 0.78 * q_max[2], 0.0, 0.0]))
    return starts


def line_steps(q_from: FloatArray, q_to: FloatArray, dq_max: FloatArray) -> list[FloatArray]:
    """The commanded q of each step from ``q_from`` to ``q_to`` on a line, |Delta q| <= dq_max.

    As few equal steps as the bound allows; the last is ``q_to`` exactly (none if equal).
    """
    q_from, q_to = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
    delta = q_to - q_from
    n = int(np.ceil(np.max(np.abs(delta) / np.asarray(dq_max, dtype=float)) - 1e-9))
    return [q_from + delta * (i / n) for i in range(1, n)] + [q_to.copy()] if n > 0 else []


def _height_mm(model: RobotModel, q: FloatArray, m: FloatArray, anchor_mm: FloatArray) -> float:
    """The lens's height above the tissue plane through ``anchor_mm`` (normal m) [mm]."""
    return float(m @ (model.probe(q).t_c0_oct - anchor_mm))


def steps_allowed(
    model: RobotModel,
    steps: Sequence[FloatArray],
    rect_px: Sequence[float],
    m: FloatArray,
    anchor_mm: FloatArray,
    min_height_mm: float,
) -> bool:
    """Every step's lens inside the rectangle and at least ``min_height_mm`` above the tissue."""
    for q in steps:
        probe = model.probe(q)
        if _inside_margins(probe.s_ck_px, rect_px).min() < 0.0:
            return False
        if float(m @ (probe.t_c0_oct - anchor_mm)) < min_height_mm:
            return False
    return True


def project_lifted(
    model: RobotModel,
    q_ref: FloatArray,
    m: FloatArray,
    anchor_mm: FloatArray,
    min_height_mm: float,
    rect_px: Sequence[float],
    q_min: FloatArray,
    q_max: FloatArray,
    dq_max: FloatArray,
    margin_px: float = 2.0,
    hold_angles: bool = False,
    budget: SearchBudget | None = None,
) -> FloatArray | None:
    """The q nearest ``q_ref`` (in steps of dq_max), the lens lifted and inside the rectangle.

    The lens ``min_height_mm`` above the tissue plane through ``anchor_mm``; None if SLSQP finds
    no such q. ``hold_angles``: alpha and beta weigh 100 times more (d and the camera make the
    height). ``budget``: the search's SLSQP iterations left (None when spent already).
    """
    budget = SearchBudget() if budget is None else budget
    if budget.exhausted:
        return None
    q_ref = np.asarray(q_ref, dtype=float)
    w = 1.0 / np.asarray(dq_max, dtype=float) ** 2
    if hold_angles:
        w[:2] *= 100.0
    inner = (rect_px[0] + margin_px, rect_px[1] + margin_px,
             rect_px[2] - margin_px, rect_px[3] - margin_px)  # fmt: skip
    sides = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    at = _ProbeMemo(model)
    cons = [
        {"type": "ineq", "fun": lambda q: np.array([float(m @ (at(q).t_c0_oct - anchor_mm))
                                                     - min_height_mm]),
         "jac": lambda q: (m @ at(q).J_r)[None, :]},
        {"type": "ineq", "fun": lambda q: _inside_margins(at(q).s_ck_px, inner),
         "jac": lambda q: np.hstack([sides @ at(q).J_m_ins, np.zeros((4, 2))])},
    ]  # fmt: skip
    r = minimize(
        lambda q: float(w @ (q - q_ref) ** 2),
        np.clip(q_ref, q_min, q_max),
        jac=lambda q: 2.0 * w * (q - q_ref),
        bounds=list(zip(q_min, q_max, strict=True)),
        constraints=cons,
        method="SLSQP",
        options={"maxiter": budget.maxiter()},
    )
    budget.take(r.nit)
    q = np.clip(r.x, q_min, q_max)
    ok = (
        _height_mm(model, q, m, anchor_mm) >= min_height_mm - IK_TOL
        and _inside_margins(model.probe(q).s_ck_px, rect_px).min() >= 0.0
    )
    return q if ok else None


def plan_motion(
    model: RobotModel,
    q_now: FloatArray,
    q_target: FloatArray,
    m: FloatArray,
    anchor_mm: FloatArray,
    lift_mm: float,
    rect_px: Sequence[float],
    q_min: FloatArray,
    q_max: FloatArray,
    dq_max: FloatArray,
    straighten_rad: Sequence[float] = (0.8, 0.4, 0.0),
    outer_rect_px: Sequence[float] | None = None,
    budget: SearchBudget | None = None,
) -> list[FloatArray] | None:
    """The commanded q of each step from ``q_now`` to ``q_target``: lift, move, descend.

    The lift and the descent: to the nearest q with the lens ``lift_mm`` above the tissue plane
    through ``anchor_mm`` (normal m) and inside the rectangle. The move between follows a
    reference in joint space, the line from the lifted start to the lifted target or, if that
    fails, through their midpoint with |beta| reduced to each of ``straighten_rad`` in turn (a
    straighter instrument sweeps less of the image as alpha turns); each step of the reference
    is projected onto the same set (lens lifted, inside), from the previous step's projection
    (so that the motion is continuous). None if a projection fails or a step leaves the
    rectangle or comes within ``lift_mm / 4`` of the tissue on the move (on the lift and the
    descent: goes more than ``lift_mm / 4`` into it). ``outer_rect_px``: the rectangle the lift
    and the descent are checked against (default ``rect_px``; a larger one where ``rect_px`` is
    shrunk by a margin the start, held at the edge, is not inside of). ``budget``: the search's
    SLSQP iterations left; None (no motion) once it is spent.
    """
    budget = SearchBudget() if budget is None else budget
    q_now = np.asarray(q_now, dtype=float)
    q_target = np.asarray(q_target, dtype=float)
    args: _LiftArgs = (m, anchor_mm, lift_mm, rect_px, q_min, q_max, dq_max)
    up_now = project_lifted(model, q_now, *args, budget=budget)
    up_target = project_lifted(model, q_target, *args, budget=budget)
    if up_now is None or up_target is None:
        return None
    floor = 0.25 * lift_mm
    lift = line_steps(q_now, up_now, dq_max)
    descend = line_steps(up_target, q_target, dq_max)
    outer = rect_px if outer_rect_px is None else outer_rect_px
    if not steps_allowed(model, lift + descend, outer, m, anchor_mm, -floor):
        return None
    for beta in straighten_rad:
        route = [up_now]
        for alpha, corner in ((up_now[0], up_now), (up_target[0], up_target)):
            ref = corner.copy()
            ref[0], ref[1] = alpha, float(np.sign(corner[1]) * min(abs(corner[1]), beta))
            q = project_lifted(model, ref, *args, hold_angles=True, budget=budget)
            if q is None:
                break
            route.append(q)
        else:
            route.append(up_target)
            moved = _projected_route(model, route, args, budget)
            if moved is not None and steps_allowed(model, moved, rect_px, m, anchor_mm, floor):
                return lift + moved + descend
    return None


_LiftArgs = tuple[Any, Any, Any, Any, Any, Any, Any]
"""project_lifted's arguments after q_ref: m, anchor_mm, min_height_mm, rect_px, q_min, q_max,
dq_max."""


def _projected_route(
    model: RobotModel, route: Sequence[FloatArray], args: _LiftArgs, budget: SearchBudget
) -> list[FloatArray] | None:
    """The steps along the lines of ``route``, each projected onto the lifted, inside set."""
    dq_max = args[-1]
    moved: list[FloatArray] = []
    q = route[0]
    for a, b in zip(route[:-1], route[1:], strict=True):
        for ref in line_steps(a, b, dq_max)[:-1]:
            projected = project_lifted(model, ref, *args, budget=budget)
            if projected is None:
                return None
            moved += line_steps(q, projected, dq_max)
            q = projected
        moved += line_steps(q, b, dq_max)
        q = b
    return moved


def _nearest_turn(q: FloatArray, alpha_now: float, lo: float, hi: float) -> FloatArray:
    """The q with alpha moved by whole turns (the roll) nearest ``alpha_now``, if in range."""
    q = q.copy()
    turns = np.round((alpha_now - q[0]) / (2.0 * np.pi))
    alpha = q[0] + 2.0 * np.pi * turns
    if lo <= alpha <= hi:
        q[0] = alpha
    return q


def plan_reconfiguration(
    model: RobotModel,
    q_now: FloatArray,
    q_initial: FloatArray,
    candidates_mm: Sequence[FloatArray],
    m: FloatArray,
    lift_mm: float,
    rect_px: Sequence[float],
    q_min: FloatArray,
    q_max: FloatArray,
    dq_max: FloatArray,
    min_change: float = 0.05,
    margin_px: float = 0.0,
    target_margin_px: float = 2.0,
    max_iterations: int | None = None,
) -> tuple[int, Reconfiguration] | None:
    """The first of ``candidates_mm`` (path points, F_c0) reachable by a lift-and-reconfigure.

    Returns (its index in ``candidates_mm``, the plan), or None if none is. A target within
    ``min_change`` (max |Delta q_i|, rad / mm) of ``q_now`` is no reconfiguration: the QP, held
    there, would hold again; that candidate is passed over.

    ``margin_px``: the motion is planned in ``rect_px`` shrunk by it on each side (its lift and
    descent checked against ``rect_px`` itself), room for the robot's error against the model
    when the plan is played open loop; ``target_margin_px``: how far inside that the target puts
    the lens (room for Algorithm 1, resuming there). ``max_iterations``: the SLSQP iterations
    the whole search may spend (:class:`SearchBudget`; None: unbounded), the deterministic bound
    on its cost: once they are spent no further candidate is tried (None, as if none were
    reachable), so that the answer is the same on any machine, however loaded.
    """
    t0 = time.perf_counter()
    budget = SearchBudget(max_iterations)
    q_now = np.asarray(q_now, dtype=float)
    starts = ik_starts(q_now, q_initial, q_max)
    inner = shrink_rect(rect_px, margin_px)
    for i, point in enumerate(candidates_mm):
        if budget.exhausted:
            return None
        q_target = solve_point_ik(model, point, m, inner, q_min, q_max, starts,
                                  margin_px=target_margin_px, budget=budget)  # fmt: skip
        if q_target is None:
            continue
        q_target = _nearest_turn(q_target, q_now[0], q_min[0], q_max[0])
        if np.max(np.abs(q_target - q_now)) < min_change:
            continue
        steps = plan_motion(model, q_now, q_target, m, np.asarray(point, dtype=float), lift_mm,
                            inner, q_min, q_max, dq_max, outer_rect_px=rect_px,
                            budget=budget)  # fmt: skip
        if steps is None:
            continue
        starts = [q_target, *starts]
        return i, Reconfiguration(
            q_steps=tuple(steps),
            q_target=q_target,
            target_mm=np.asarray(point, dtype=float),
            plan_time_s=time.perf_counter() - t0,
            search_iterations=budget.spent,
        )
    return None


class EdgeHold:
    """The probe held at a visibility edge: a visibility row active, the desired point still.

    :meth:`update` after each QP step with where the desired point is (Algorithm 1's k, and the
    sub-point on its segment, control/sub_points.py); true once ``hold_steps`` steps at the same
    desired point had a visibility row of eq. (20) active.
    """

    def __init__(self, hold_steps: int) -> None:
        self.hold_steps = hold_steps
        self._at: tuple[int, int] | None = None
        self._count = 0

    def update(self, at: tuple[int, int], rows: Sequence[str]) -> bool:
        if at != self._at:
            self._at, self._count = at, 0
        if any(name.startswith("visibility") for name in rows):
            self._count += 1
        return self._count >= self.hold_steps

    def reset(self) -> None:
        self._at, self._count = None, 0
