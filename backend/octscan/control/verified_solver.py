"""Never move on an unverified QP solution.

Each step: osqp (warm-started) first; its iterate is polished on the active set it identifies
and kept only if the KKT residuals of the polished point and its refinement correction are
within tolerance (both computed in :mod:`octscan.control.polish`; :mod:`octscan.control.kkt`
writes the same residuals independently for the tests). Otherwise the exact dense solver (daqp)
solves the same problem; its answer is polished and checked the same way. If that fails too the
step holds (Delta q = 0, which is feasible whenever the probe is inside its visibility rectangle
and the joints inside their ranges). Each outcome is counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from octscan.control.exact_solver import solve_exact
from octscan.control.kkt import KktResiduals
from octscan.control.osqp_solver import OsqpQpSolver, OsqpSettings, RawSolution
from octscan.control.polish import polish
from octscan.control.qp import QpProblem
from octscan.control.tasks.base import N_DOF
from octscan.types import FloatArray

_NOT_VERIFIED = KktResiduals(np.inf, np.inf, np.inf)


@dataclass
class SolveCounts:
    """How the steps were solved."""

    osqp: int = 0
    exact_fallback: int = 0
    held: int = 0

    @property
    def total(self) -> int:
        return self.osqp + self.exact_fallback + self.held


@dataclass(frozen=True)
class VerifiedSolution:
    """The increment to apply and how it was obtained."""

    dq: FloatArray
    """(5,) [rad, rad, mm, mm, mm]; zeros when held."""
    y: FloatArray
    """Duals (one per row of A), osqp's sign convention; zeros when held."""
    source: str
    """``"osqp"``, ``"exact"`` or ``"hold"``."""
    osqp_status: str
    osqp_iterations: int
    kkt: KktResiduals
    solve_time_s: float


@dataclass(frozen=True)
class Tolerances:
    """Acceptance thresholds of the KKT check."""

    primal: float = 1e-7
    """Largest constraint violation [px, rad or mm]."""
    dual: float = 1e-9
    """Largest relative stationarity and complementarity residual."""
    x_correction: float = 1e-6
    """Largest refinement correction of Delta q accepted [rad or mm] (see polish.py)."""
    active_slack: float = 1e-3
    """A row within this (relative) slack of a bound is taken as active when polishing."""


@dataclass
class VerifiedQpSolver:
    """osqp with verification and an exact fallback; see the module docstring."""

    settings: OsqpSettings = field(default_factory=OsqpSettings)
    tolerances: Tolerances = field(default_factory=Tolerances)
    counts: SolveCounts = field(default_factory=SolveCounts)

    def __post_init__(self) -> None:
        self._osqp = OsqpQpSolver(self.settings)

    def solve(self, problem: QpProblem) -> VerifiedSolution:
        t0 = time.perf_counter()
        raw = self._osqp.solve(problem)
        source = "osqp"
        verified = self._polish_and_check(problem, raw) if raw.ok else None
        if verified is None:
            source = "exact"
            exact = solve_exact(problem)
            verified = self._polish_and_check(problem, exact) if exact.ok else None
        if verified is None:
            self.counts.held += 1
            return VerifiedSolution(
                dq=np.zeros(N_DOF),
                y=np.zeros(problem.l.size),
                source="hold",
                osqp_status=raw.status,
                osqp_iterations=raw.iterations,
                kkt=_NOT_VERIFIED,
                solve_time_s=time.perf_counter() - t0,
            )
        x, y, kkt = verified
        if source == "osqp":
            self.counts.osqp += 1
        else:
            self.counts.exact_fallback += 1
        # Remove the (verified, tiny) violations of the box so that no joint bound is ever
        # crossed, even by round-off.
        return VerifiedSolution(
            dq=np.clip(x, problem.box_lower, problem.box_upper),
            y=y,
            source=source,
            osqp_status=raw.status,
            osqp_iterations=raw.iterations,
            kkt=kkt,
            solve_time_s=time.perf_counter() - t0,
        )

    def _polish_and_check(
        self, problem: QpProblem, candidate: RawSolution
    ) -> tuple[FloatArray, FloatArray, KktResiduals] | None:
        """The polished candidate if it passes the KKT check, else None."""
        tol = self.tolerances
        polished = polish(problem, candidate.x, candidate.y, tol.active_slack, tol.primal)
        if polished is None or not polished[2].within(tol.primal, tol.dual, tol.x_correction):
            return None
        return polished
