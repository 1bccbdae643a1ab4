"""Regularization (Section IV-A): M_a = I makes M positive definite, so the QP has one solution."""

from __future__ import annotations

import numpy as np

from octscan.control.tasks.base import N_DOF, QuadraticTerm

_TERM = QuadraticTerm(M=np.eye(N_DOF), c=np.zeros(N_DOF))


def regularization_term() -> QuadraticTerm:
    """M_a = I_5, c_a = 0."""
    return _TERM
