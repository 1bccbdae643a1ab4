"""The QP's objective terms, one per file: each returns its (M, c) of Section IV.

Every term is written for the full increment Delta q = [alpha, beta, d, q_x, q_y]
[rad, rad, mm, mm, mm]; the weighted sum of eq. (6) is taken in :mod:`octscan.control.qp`.
"""

from octscan.control.tasks.base import QuadraticTerm

__all__ = ["QuadraticTerm"]
