"""One control step (Algorithm 1, lines 7-12): observations in, a verified Delta q out."""

from __future__ import annotations

import time
from dataclasses import dataclass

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
from octscan.control.limits.visibility import visibility_rows
from octscan.control.normal_filter import filter_normal
from octscan.control.qp import QpProblem, QpTerms, Weights, build_qp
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
    penetration_mm: float | None = None
    """How far the sheath is pressed into the tissue, as the OCT B-scan shows it [mm] (None:
    not measured); the contact hysteresis regulates it (contact_hysteresis.py)."""
    lens_step_bound_mm: float | None = None
    """The lens' motion along the tissue this step is limited to (limits/lens_step.py) [mm],
    when the image error is within ``ControllerParams.lens_step_within_px``; None: no limit. The
    scan's, set with the sub-points the desired point advances by (scan/stepper.py)."""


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
            model.J_m_ins, obs.s_m_px, p.visibility_rect_px, p.horizon_steps
        )
        q_ref = model.q if obs.q_command is None else obs.q_command
        lower, upper = increment_bounds(
            q_ref, p.limits.q_min, p.limits.q_max, p.limits.dq_min, p.limits.dq_max
        )
        return build_qp(terms, p.weights, visibility, lower, upper), eta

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
        dq = np.array(solution.dq, dtype=float)
        bound = obs.lens_step_bound_mm
        if bound is not None and (
            float(np.linalg.norm(obs.s_m_px - obs.p_d_px)) <= self.params.lens_step_within_px
        ):
            dq = limit_lens_step(obs.model.J_r, m, dq, bound)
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


def _finite(problem: QpProblem) -> bool:
    return bool(
        np.all(np.isfinite(problem.M))
        and np.all(np.isfinite(problem.c))
        and np.all(np.isfinite(problem.A))
        and not np.any(np.isnan(problem.l))
        and not np.any(np.isnan(problem.u))
    )
