"""A quadratic objective term 1/2 Delta q^T M Delta q + c^T Delta q."""

from __future__ import annotations

from dataclasses import dataclass

from octscan.types import FloatArray

N_DOF = 5
"""Size of Delta q."""


@dataclass(frozen=True)
class QuadraticTerm:
    """M (5, 5) positive semi-definite and c (5,), in the units of Delta q."""

    M: FloatArray
    c: FloatArray
