"""One control step (Algorithm 1, lines 7-12): observations in, a verified Delta q out."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from octscan.control.contact_hysteresis import (
    ContactMemory,
    HysteresisSettings,
    contact_eta,
    remember,
)
from octscan.control.contact_state import ContactState, EtaLevels
from octscan.control.limits.actuators import increment_bounds
from octscan.control.limits.lens_step import limit_lens_step
from octscan.control.limits.push import PUSH_TOL_MM, push_mm, push_row, push_step_scale
from octscan.control.limits.visibility import (
    clear_of_edges,
    passing_steps,
    visibility_rows,
    visibility_step_scale,
)
from octscan.control.normal_filter import filter_normal
from octscan.control.qp import PUSH_ROW, QpProblem, QpTerms, Weights, build_qp
from octscan.control.tasks.camera_displacement import camera_displacement_term
from octscan.control.tasks.contact import contact_term
from octscan.control.tasks.image_position import image_position_term
from octscan.control.tasks.orientation import orientation_term
from octscan.control.tasks.regularization import regularization_term
from octscan.control.tasks.smoothing import smoothing_term
from octscan.control.verified_solver import VerifiedQpSolver, VerifiedSolution
from octscan.errors import SolverError
from octscan.kinematics.robot import ProbeKinematics
from octscan.types import FloatArray

PUSH_CORRECTIONS = 3
"""Re-solves with the push row lowered by the curvature's excess, at most (Controller.step)."""


@dataclass(frozen=True)
class ActuatorLimits:
    """q in [q_min, q_max] and |Delta q| per step in [dq_min, dq_max], each (5,)."""

    q_min: FloatArray
    q_max: FloatArray
    dq_min: FloatArray
    dq_max: FloatArray


@dataclass(frozen=True)
class ControllerParams:
    """Everything that parameterizes the QP (Section V's values are the defaults in configs/)."""

    weights: Weights
    eta: EtaLevels
    horizon_steps: float
    """N of eq. (20)."""
    visibility_rect_px: tuple[float, float, float, float]
    """(u_min, v_min, u_max, v_max) in the current image."""
    limits: ActuatorLimits
    contact_hysteresis: HysteresisSettings = HysteresisSettings(enabled=False)
    """When a contact step retracts (contact_hysteresis.py); disabled: at every one (IV-D)."""
    normal_filter_gain: float = 1.0
    """Gain of the filter on m (normal_filter.py); 1: m as it comes (the paper)."""
    lens_step_within_px: float = 10.0
    """Beyond this image error (an approach to a point, not tracking) the limit on the lens'
    motion (``Observation.lens_step_bound_mm``) does not act."""
    max_push_mm: float | None = None
    """The bound on the lens' push past the tissue surface (limits/push.py) [mm]; None: no bound
    (eq. 6 as the paper writes it). It acts where the observation gives the surface."""
    sheath_radius_mm: float = 0.0
    """The sheath's radius, for the height at which it touches the surface [mm]."""


@dataclass(frozen=True)
class Observation:
    """What the controller knows at the start of a step (Algorithm 1, lines 3-6).

    ``model`` is the kinematic model evaluated at the controller's configuration estimate; it
    gives the Jacobians. The measured quantities may differ from the model's (model errors).
    """

    model: ProbeKinematics
    n: FloatArray
    """Probe direction, from pose estimation (3,)."""
    s_m_px: FloatArray
    """Probe position in the current image (2,) [px]."""
    p_d_px: FloatArray
    """Desired position in the current image (2,) [px] (Remark 1)."""
    m: FloatArray
    """Tissue normal, unit, pointing out of the tissue (3,)."""
    contact: ContactState
    q_command: FloatArray | None = None
    """The commanded configuration the step's increment is added to (Algorithm 1, line 12)
    [rad, rad, mm, mm, mm]: the actuator bounds (eq. 18) hold it in [q_min, q_max]. None: the
    model's q (model mode, where the two are the same). In images mode the model's q is the
    registered estimate, which stays below a limit the robot's servo clamped while the
    command, bounded around it, would wind up past the limit."""
    s_command_px: FloatArray | None = None
    """Where the commanded configuration puts the probe in the current image (2,) [px], held to
    the visibility rectangle beside ``s_m_px`` (limits/visibility.py): a robot whose joints lag
    its commands (the live loop senses joint states behind them) still carries out what it was
    told. None: ``s_m_px`` alone (images mode, where the model's point is no measurement)."""
    passing_check: bool = False
    """With ``s_command_px``: hold eq. (20) also for the configurations the robot passes through
    on its way to the command (limits/visibility.py, ``passing_steps``): a robot moving in real
    time, its joints arriving one after another while the probe is seen. False: the step's end
    only (a plant stepped from command to command)."""
    penetration_mm: float | None = None
    """How far the sheath is pressed into the tissue, as the OCT B-scan shows it [mm] (None:
    not measured); the contact hysteresis regulates it (contact_hysteresis.py)."""
    lens_step_bound_mm: float | None = None
    """The lens' motion along the tissue this step is limited to (limits/lens_step.py) [mm],
    when the image error is within ``ControllerParams.lens_step_within_px``; None: no limit. The
    scan's, set with the sub-points the desired point advances by (scan/stepper.py)."""
    surface_point_mm: FloatArray | None = None
    """A point of the tissue surface the controller believes in, F_c0 (3,) [mm]; with
    ``surface_normal`` the plane the push bound (``ControllerParams.max_push_mm``) holds the lens
    of ``model`` to. None: no push bound this step."""
    surface_normal: FloatArray | None = None
    """That plane's unit normal, out of the tissue (3,); None: the step's m. Not the tasks' m:
    a normal disturbed by psi (Table I) tilts a plane through a point 10-20 mm away from the lens
    by millimetres there, and the bound would act on a push that is not there."""
    model_at: Callable[[FloatArray], ProbeKinematics] | None = None
    """The kinematic model at any q, for the push bound's check of the step's end (the row is
    the Jacobian's prediction; limits/push.py). None: the row alone."""


@dataclass(frozen=True)
class ControlStep:
    """The result of one step."""

    dq: FloatArray
    problem: QpProblem
    solution: VerifiedSolution
    eta_mm: float
    m: FloatArray
    """The tissue normal the QP used (the observation's, filtered by ``normal_filter_gain``)."""
    build_time_s: float
    step_time_s: float
    """Build + solve."""


class Controller:
    """Builds and solves eq. (6) once per step.

    Between steps it keeps the solver's warm start, the last increment (for the smoothing term)
    and the contact hysteresis's memory; :meth:`build` reads them, :meth:`step` updates them.
    """

    def __init__(self, params: ControllerParams, solver: VerifiedQpSolver | None = None) -> None:
        self.params = params
        self.solver = solver or VerifiedQpSolver()
        self.dq_previous = np.zeros(5)
        """The last step's Delta q (0 before the first)."""
        self.contact_memory = ContactMemory()
        self.m_filtered: FloatArray | None = None
        """The filtered normal of the last step (None before the first)."""
        self.steps_filtered = 0
        """The number of normal estimates filtered so far."""

    def _eta(self, obs: Observation) -> tuple[float, bool]:
        p = self.params
        return contact_eta(
            p.eta, p.contact_hysteresis, self.contact_memory, obs.contact, obs.penetration_mm
        )

    def normal(self, obs: Observation) -> FloatArray:
        """The m this step uses: the observation's, through the filter."""
        return filter_normal(
            self.m_filtered, obs.m, self.params.normal_filter_gain, self.steps_filtered
        )

    def build(self, obs: Observation) -> tuple[QpProblem, float]:
        """The QP of this step, and the eta used (Algorithm 1, lines 8-10)."""
        p = self.params
        model = obs.model
        eta, _ = self._eta(obs)
        m = self.normal(obs)
        terms = QpTerms(
            orientation=orientation_term(obs.n, model.J_d, m),
            image=image_position_term(model.J, obs.s_m_px - obs.p_d_px),
            depth=contact_term(model.J_r, m, eta),
            camera=camera_displacement_term(model.q[3:5]),
            regularization=regularization_term(),
            smoothing=smoothing_term(self.dq_previous, p.limits.dq_max)
            if p.weights.smoothing > 0
            else None,
        )
        visibility = visibility_rows(
            model.J_m_ins, obs.s_m_px, p.visibility_rect_px, p.horizon_steps, obs.s_command_px
        )
        q_ref = model.q if obs.q_command is None else obs.q_command
        lower, upper = increment_bounds(
            q_ref, p.limits.q_min, p.limits.q_max, p.limits.dq_min, p.limits.dq_max
        )
        push = None
        if p.max_push_mm is not None and obs.surface_point_mm is not None:
            m_s = m if obs.surface_normal is None else obs.surface_normal
            now = push_mm(model.t_c0_oct, model.n, m_s, obs.surface_point_mm, p.sheath_radius_mm)
            push = push_row(model.J_r, m_s, believed_push_mm(now, obs.contact), p.max_push_mm,
                            lower, upper)  # fmt: skip
        return build_qp(terms, p.weights, visibility, lower, upper, push), eta

    def step(self, obs: Observation) -> ControlStep:
        """Algorithm 1, lines 8-11: build the QP and solve it to a verified optimum."""
        t0 = time.perf_counter()
        problem, eta = self.build(obs)
        t1 = time.perf_counter()
        if not _finite(problem):
            # A lost probe or a NaN measurement: refuse to solve rather than move on garbage.
            raise SolverError(
                "QP data is not finite (a measurement or the model gave NaN/inf)", problem
            )
        solution = self.solver.solve(problem)
        m = self.normal(obs)
        push_at = self._push_at(obs, m)
        if push_at is not None:
            problem, solution = self._correct_push(problem, solution, *push_at)
        dq = np.array(solution.dq, dtype=float)
        bound = obs.lens_step_bound_mm
        if bound is not None and (
            float(np.linalg.norm(obs.s_m_px - obs.p_d_px)) <= self.params.lens_step_within_px
        ):
            dq = limit_lens_step(obs.model.J_r, m, dq, bound)
        if push_at is not None:
            at, limit = push_at
            scale = push_step_scale(lambda s: at(s * dq), limit)
            dq = dq if scale == 1.0 else dq * scale
        dq = self._keep_visible(obs, dq)
        t2 = time.perf_counter()
        _, retracted = self._eta(obs)
        push_mm = -float(m @ obs.model.J_r @ dq)
        self.contact_memory = remember(self.contact_memory, obs.contact, retracted, push_mm)
        self.dq_previous = dq
        self.m_filtered = m
        self.steps_filtered += 1
        return ControlStep(
            dq=dq,
            problem=problem,
            solution=solution,
            eta_mm=eta,
            m=m,
            build_time_s=t1 - t0,
            step_time_s=t2 - t0,
        )

    def _keep_visible(self, obs: Observation, dq: FloatArray) -> FloatArray:
        """Eq. (20) on the kinematics and on the way there, not only its linearisation.

        Where the commanded q's image point is known (``obs.s_command_px``, model mode) the
        step is scaled back until the model's probe at q + s Delta q, and with
        ``obs.passing_check`` at q plus each corner of s Delta q (limits/visibility.py,
        :func:`passing_steps`), is no further outside the rectangle than at q. Far from every
        edge (:func:`clear_of_edges`) nothing is computed.
        """
        model_at, start = obs.model_at, obs.s_command_px
        if start is None or model_at is None:
            return dq
        rect = self.params.visibility_rect_px
        if clear_of_edges(start, obs.model.J_m_ins, dq, rect):
            return dq
        q = obs.model.q if obs.q_command is None else obs.q_command
        corners = passing_steps(dq) if obs.passing_check else [dq]

        def points_at(s: float) -> list[FloatArray]:
            return [model_at(q + s * c).s_ck_px for c in corners]

        scale = visibility_step_scale(points_at, start, rect)
        return dq if scale == 1.0 else dq * scale

    def _push_at(
        self, obs: Observation, m: FloatArray
    ) -> tuple[Callable[[FloatArray], float], float] | None:
        """The push after a step Delta q on the model, and its limit max(b, p) (None: no bound)."""
        p, point, model_at = self.params, obs.surface_point_mm, obs.model_at
        if p.max_push_mm is None or point is None or model_at is None:
            return None
        m_s = m if obs.surface_normal is None else obs.surface_normal
        q, r = obs.model.q, p.sheath_radius_mm

        def at(dq: FloatArray) -> float:
            probe = model_at(q + dq)
            return push_mm(probe.t_c0_oct, probe.n, m_s, point, r)

        now = push_mm(obs.model.t_c0_oct, obs.model.n, m_s, point, r)
        believed = believed_push_mm(now, obs.contact)
        # The model's push may exceed the believed one by what the B-scan corrected.
        return at, max(p.max_push_mm, believed) + (now - believed)

    def _correct_push(
        self,
        problem: QpProblem,
        solution: VerifiedSolution,
        at: Callable[[FloatArray], float],
        limit_mm: float,
    ) -> tuple[QpProblem, VerifiedSolution]:
        """Re-solve with the push row lowered by what the kinematics' curvature added.

        The row bounds the Jacobian's prediction; a step that bends the lens along an arc ends
        deeper than predicted, and at the bound (row upper 0) the scaling alone would stop the
        step. Lowering the row's upper bound by the excess (up to ``PUSH_CORRECTIONS`` times)
        lets the step move on the surface; a correction the solver cannot solve is not taken.
        """
        if problem.l.size <= PUSH_ROW:
            return problem, solution
        for _ in range(PUSH_CORRECTIONS):
            excess = at(np.asarray(solution.dq, dtype=float)) - limit_mm
            if not excess > PUSH_TOL_MM:
                break
            upper = problem.u.copy()
            upper[PUSH_ROW] -= excess
            lowered = replace(problem, u=upper)
            again = self.solver.solve(lowered)
            if again.source == "hold":
                break
            problem, solution = lowered, again
        return problem, solution


def believed_push_mm(model_push_mm: float, contact: ContactState) -> float:
    """The push the controller believes in: its model's, unless the B-scan says otherwise.

    Out of contact (states I and II) the sheath presses nothing, whatever the model says: a
    model whose lens is past the surface without contact is off (model errors; the plane not
    where it was believed), and the push is taken as 0 there, so that the bound lets the lens
    approach by ``max_push_mm`` per step until the contact is seen. In contact the model's.
    """
    if contact is ContactState.CONTACT:
        return model_push_mm
    return min(model_push_mm, 0.0)


def _finite(problem: QpProblem) -> bool:
    return bool(
        np.all(np.isfinite(problem.M))
        and np.all(np.isfinite(problem.c))
        and np.all(np.isfinite(problem.A))
        and not np.any(np.isnan(problem.l))
        and not np.any(np.isnan(problem.u))
    )
