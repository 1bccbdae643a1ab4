"""Registration of the instrument model on the markers' image positions (Section VI-A, eqs 21-22).

Given the filtered image positions p_reg = [p_1,k p_2,k] of the two markers, find the increment
Delta q_ins of q_ins = [alpha, beta, d] that brings the model's markers onto them:

    min_{Delta q_ins} || H_reg (t_reg + J_reg Delta q_ins) - p_reg ||^2             (21)

which is the QP

    min 1/2 Delta q_ins' M_reg Delta q_ins + Delta q_ins' c_reg                      (22)
    M_reg = (H_reg J_reg)' (H_reg J_reg),  c_reg = (H_reg J_reg)' (H_reg t_reg - p_reg)

with t_reg the markers' positions in F_ck at the current estimate and J_reg their Jacobians
(the instrument's constant-curvature model, :meth:`RobotModel.point_ck`). H_reg is the camera's
projection linearized at each marker: the projection itself for H_reg t_reg and its Jacobian, the
interaction matrix L_s of eq. (4), for H_reg J_reg (the paper's H_i = K / Z_i keeps Z_i fixed;
L_s also carries the depth change). The linearization is re-taken at the new estimate for a few
Gauss-Newton passes per step, so the estimate converges to the reprojection minimum rather than
to its first-order guess.

Two markers give four equations for three unknowns, the minimum for a unique solution (paper,
end of VI-A), but a poorly conditioned one: seen by one camera, a change of bending traded for
one of insertion moves the markers' images very little, so a small error of the model's lengths
moves the estimate far along that direction (a 0.5 mm longer probe: 12 deg on the direction n at
some poses, with residuals of 0.01 px). The joint encoders are a measurement too: the QP adds the
prior (q_ins - q_enc)' P (q_ins - q_enc), P = diag(prior_sigma)^-2, towards the configuration the
motors report (exact for alpha and d, off by the backlash for beta), which bounds that drift
(docs/perception.md); the images still decide within it. A small damping ``damping_px2``
||Delta q_ins||^2 keeps the QP strictly convex with the prior off. Joint limits
bound the estimate: the QP is solved in closed form when its minimizer respects them, by osqp
(with polishing) otherwise. Each marker's rows are weighted by the inverse of its filter's
standard deviation, so a marker carried on the model alone counts less than a seen one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from octscan.kinematics.robot import RobotModel
from octscan.types import FloatArray

N_INS = 3


@dataclass(frozen=True)
class Registration:
    """The result of one step's registration."""

    q_ins: FloatArray
    """[alpha_rad, beta_rad, d_mm] (3,)."""
    residual_px: FloatArray
    """(2,) distance between each model marker and its filtered image position after the fit."""
    iterations: int
    bounded: bool
    """Whether a joint limit was active (the QP went to osqp)."""
    solve_time_s: float


def marker_sigmas_mm(model: RobotModel, offsets_from_lens_mm: FloatArray) -> FloatArray:
    """Arc lengths from the bending section's base of markers this far behind the lens [mm]."""
    sigmas = model.instrument.lens_sigma_mm - np.asarray(offsets_from_lens_mm, dtype=float)
    if np.any(sigmas < 0):
        raise ValueError("a marker offset puts it before the base of the bending section")
    return sigmas


class Registrar:
    """Solves eqs. (21)-(22) each step from the previous estimate."""

    def __init__(
        self,
        model: RobotModel,
        marker_sigma_mm: FloatArray,
        q_ins_min: FloatArray,
        q_ins_max: FloatArray,
        iterations: int = 3,
        damping_px2: float = 1e-2,
        prior_sigma: FloatArray | None = None,
    ) -> None:
        self.model = model
        self.sigma_mm = np.asarray(marker_sigma_mm, dtype=float)
        self.q_min = np.asarray(q_ins_min, dtype=float)
        self.q_max = np.asarray(q_ins_max, dtype=float)
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        if not damping_px2 >= 0:
            raise ValueError(f"damping_px2 must be >= 0, got {damping_px2}")
        self.iterations = iterations
        self.damping_px2 = damping_px2
        if prior_sigma is None:
            self.prior_weight = np.zeros(N_INS)
        else:
            sigma = np.asarray(prior_sigma, dtype=float)
            if sigma.shape != (N_INS,) or not np.all(sigma > 0):
                raise ValueError("prior_sigma needs 3 positive values [rad, rad, mm]")
            self.prior_weight = 1.0 / sigma**2

    def project_markers(self, q_ins: FloatArray) -> FloatArray:
        """(2, 2): the model's markers at q_ins in the image [px]."""
        cam = self.model.camera
        return np.array([cam.project(self.model.point_ck(q_ins, s)[0]) for s in self.sigma_mm])

    def _linearize(self, q_ins: FloatArray) -> tuple[FloatArray, FloatArray]:
        """H_reg t_reg (4,) [px] and H_reg J_reg (4, 3) at q_ins."""
        cam = self.model.camera
        proj, jac = [], []
        for s in self.sigma_mm:
            t, J = self.model.point_ck(q_ins, s)
            proj.append(cam.project(t))
            jac.append(cam.interaction_matrix(t) @ J)
        return np.concatenate(proj), np.vstack(jac)

    def register(
        self,
        q_ins_start: FloatArray,
        p_reg_px: FloatArray,
        marker_sigma_px: FloatArray,
        q_ins_encoders: FloatArray | None = None,
        prior_scale: float = 1.0,
    ) -> Registration:
        """q_ins from the filtered marker positions p_reg (2, 2) and their std devs (2,) [px].

        Starts from ``q_ins_start`` (the previous estimate plus the commanded increment); the
        prior pulls towards ``q_ins_encoders`` (default: the start), with its standard
        deviations multiplied by ``prior_scale``.
        """
        t0 = time.perf_counter()
        q = np.clip(np.asarray(q_ins_start, dtype=float), self.q_min, self.q_max)
        q_enc = q.copy() if q_ins_encoders is None else np.asarray(q_ins_encoders, dtype=float)
        P = np.diag(self.prior_weight / prior_scale**2)
        p = np.asarray(p_reg_px, dtype=float).reshape(4)
        w = np.repeat(1.0 / np.maximum(np.asarray(marker_sigma_px, dtype=float), 1e-3), 2)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError("registration needs finite marker positions and a finite prior")
        bounded = False
        done = 0
        for _ in range(self.iterations):
            done += 1
            proj, HJ = self._linearize(q)
            if not (np.all(np.isfinite(proj)) and np.all(np.isfinite(HJ))):
                break  # a marker behind the camera: keep the last estimate
            A = w[:, None] * HJ
            r = w * (proj - p)
            # M_reg and c_reg of eq. (22), with the encoders' prior and the damping.
            M = A.T @ A + P + self.damping_px2 * np.eye(N_INS)
            c = A.T @ r + P @ (q - q_enc)
            lo, hi = self.q_min - q, self.q_max - q
            dq = np.linalg.solve(M, -c)
            if np.any(dq < lo) or np.any(dq > hi):
                dq = _bounded_qp(M, c, lo, hi)
                bounded = True
            q = np.clip(q + dq, self.q_min, self.q_max)
            if np.max(np.abs(dq)) < 1e-7:
                break
        residual = np.linalg.norm(self.project_markers(q) - p.reshape(2, 2), axis=1)
        return Registration(q, residual, done, bounded, time.perf_counter() - t0)


def _bounded_qp(M: FloatArray, c: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Min 1/2 x'Mx + c'x s.t. lo <= x <= hi with osqp (a joint limit is active)."""
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(M)),
        c,
        sp.identity(N_INS, format="csc"),
        lo,
        hi,
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=4000,
        polishing=True,
    )
    result = solver.solve(raise_error=False)
    x = np.asarray(result.x, dtype=float)
    if not np.all(np.isfinite(x)):
        return np.clip(np.zeros(N_INS), lo, hi)
    return np.clip(x, lo, hi)
