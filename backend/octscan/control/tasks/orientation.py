"""Orientation task (Section IV-B): keep the probe parallel to the tissue, n^T m = 0."""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import N_DOF, QuadraticTerm
from octscan.types import FloatArray


def orientation_term(n: FloatArray, J_d: FloatArray, m: FloatArray) -> QuadraticTerm:
    """Eqs. (9)-(10): min [(n_k + J_da Delta q)^T m]^2.

    M_o = J_da^T m m^T J_da and c_o = J_da^T m n_k^T m, with J_da = [J_d 0_3x3].

    Args:
        n: probe direction (3,).
        J_d: dn/d[alpha, beta] (3, 2) [1/rad], eq. (5).
        m: tissue normal (3,), unit.
    """
    g = np.zeros(N_DOF)
    g[:2] = J_d.T @ m  # J_da^T m
    return QuadraticTerm(M=np.outer(g, g), c=g * float(n @ m))
