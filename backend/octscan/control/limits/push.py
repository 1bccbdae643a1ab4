"""A bound on how far the lens is commanded past the tissue surface: -m^T J_r Delta q <= b - p.

The contact task (eqs. 15-16, Section IV-D) is a soft term of eq. (6), weighted against the
image task in mm^2 against px^2. Far from its desired point (an initial positioning 150-200 px
away) the image task saturates every joint's step bound and the approach, the bending and the
camera drive the lens through the surface: 22 mm past it within four steps on a drawn path,
15 mm held while tracking (docs/interpretations.md, the push bound). A rigid tissue absorbs it in
simulation; a real one would be pressed by that much.

The bound is a linear row of the QP: with p the current push (the depth of the controller's
lens below the height where the sheath just touches the surface it believes in, :func:`push_mm`)
and b = ``control.max_push_mm``, the predicted push after the step, p - m^T J_r Delta q, stays
within b. The row's upper bound is max(0, b - p): Delta q = 0 always satisfies it, so the QP stays
feasible with the box and eq. (20), and a push already past b (a model error, the kinematics'
curvature within a step) is never increased, while the contact task's eta_3 retracts it. Its
lower bound is finite and out of reach of the box (the solvers' polish and KKT check take finite
bounds).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray


@dataclass(frozen=True)
class PushRow:
    """lower <= a Delta q <= upper, a = -m^T J_r (5,) [mm/rad, mm/mm]: the push increment."""

    a: FloatArray
    lower_mm: float
    upper_mm: float


def push_mm(
    t_c0_mm: FloatArray,
    n: FloatArray,
    m: FloatArray,
    surface_point_mm: FloatArray,
    sheath_radius_mm: float,
) -> float:
    """How far the lens is past the height where the sheath touches the plane (m, P0) [mm].

    The sheath touches a plane when the lens is r sin(n, m) above it (the gap in the imaging
    plane, h / sin(n, m) - r, is 0: world/contact_model.py); the push is that height minus the
    lens' height m^T (t - P0), negative when the sheath is clear of the surface.
    """
    mm = np.asarray(m, dtype=float)
    cos_nm = float(np.asarray(n, dtype=float) @ mm)
    touch_mm = sheath_radius_mm * math.sqrt(max(0.0, 1.0 - cos_nm * cos_nm))
    height_mm = float(mm @ (np.asarray(t_c0_mm, dtype=float) - np.asarray(surface_point_mm)))
    return touch_mm - height_mm


def push_row(
    J_r: FloatArray,
    m: FloatArray,
    push_now_mm: float,
    max_push_mm: float,
    dq_lower: FloatArray,
    dq_upper: FloatArray,
) -> PushRow:
    """The row -m^T J_r Delta q <= max(0, b - p) (module doc), for the box [dq_lower, dq_upper]."""
    if not max_push_mm > 0:
        raise ValueError(f"max_push_mm must be > 0, got {max_push_mm}")
    a = -(np.asarray(m, dtype=float) @ np.asarray(J_r, dtype=float))
    # The largest |a Delta q| the box allows, so that the lower bound can never be active.
    reach = float(np.abs(a) @ np.maximum(np.abs(dq_lower), np.abs(dq_upper)))
    return PushRow(a=a, lower_mm=-(2.0 * reach + 1.0), upper_mm=max(0.0, max_push_mm - push_now_mm))


PUSH_TOL_MM = 1e-6
"""A push within this of the bound holds it (round-off)."""
SCALE_HALVINGS = 20
"""Bisection steps of :func:`push_step_scale` (the scale to 1e-6 of the step)."""


def push_step_scale(push_at: Callable[[float], float], limit_mm: float) -> float:
    """The largest s in [0, 1] (to 2^-20) with ``push_at(s)`` <= ``limit_mm``: a step scaled back.

    The row bounds the push the Jacobian predicts; the kinematics curve within a step (a bend of
    0.157 rad moves the lens by ~5 mm on an arc), and on the far first point of a drawn path the
    lens went 0.3 mm further than predicted. ``push_at(s)`` is the push [mm] with the lens of
    q + s Delta q on the model; the step is scaled back until it holds (scaling towards 0 keeps
    every constraint that Delta q = 0 satisfies, limits/lens_step.py). ``push_at(0)`` is taken
    to hold (``limit_mm`` is max(b, p): a push past b is not increased).
    """
    if push_at(1.0) <= limit_mm + PUSH_TOL_MM:
        return 1.0
    ok, bad = 0.0, 1.0
    for _ in range(SCALE_HALVINGS):
        mid = 0.5 * (ok + bad)
        if push_at(mid) <= limit_mm + PUSH_TOL_MM:
            ok = mid
        else:
            bad = mid
    return ok
