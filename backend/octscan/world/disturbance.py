"""Errors the kinematic simulation can inject (Table I and Section V)."""

from __future__ import annotations

import math

import numpy as np

from octscan.types import FloatArray


def perturb_in_cone(
    m: FloatArray, aperture_rad: float, rng: np.random.Generator, by_solid_angle: bool = False
) -> FloatArray:
    """A unit vector drawn at random in the cone of full ``aperture`` around m.

    Table I's psi is the cone's aperture, so the angle to m is at most psi / 2. The azimuth is
    uniform; the angle to m is uniform in [0, psi/2] (default), or distributed so that directions
    are uniform over the cone's solid angle (``by_solid_angle``), which puts more of them near
    the rim (docs/interpretations.md#normal-disturbance).
    """
    if aperture_rad <= 0.0:
        return m.copy()
    half = 0.5 * aperture_rad
    if by_solid_angle:
        cos_t = 1.0 - rng.random() * (1.0 - math.cos(half))
    else:
        cos_t = math.cos(half * rng.random())
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * rng.random()
    a = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(m, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(m, e1)
    return cos_t * m + sin_t * (math.cos(phi) * e1 + math.sin(phi) * e2)


class Backlash:
    """Dead-band backlash of a tendon-driven joint: the output lags the input by up to width/2.

    When the input reverses, the output stays still until the slack of ``width`` is taken up.
    """

    def __init__(self, width: float, initial: float) -> None:
        self.half = 0.5 * width
        self.output = initial

    def __call__(self, command: float) -> float:
        if command - self.output > self.half:
            self.output = command - self.half
        elif self.output - command > self.half:
            self.output = command + self.half
        return self.output
