"""A first-order filter on the tissue normal m (issue 16, smooth motion).

The tissue is a slowly varying surface; its normal estimate is not (Table I draws a fresh
disturbance of up to psi/2 at every step). Taken as it comes, every draw makes the orientation
task swing the probe, and the other joints follow (insertion d and the camera at their step
bounds). The controller uses instead the exponentially weighted mean of the estimates on the
sphere,

    m_f,k = normalize((1 - g_k) m_f,k-1 + g_k m_k),   g_k = max(g, 1 / (k + 1)),

with the gain g in (0, 1]; g = 1 is the estimate as it comes (the paper). The first 1/g steps
average all the estimates so far (g_k = 1/(k+1)), so that the first estimate's error does not
linger for 1/g steps. For a tissue whose normal changes, g sets the lag: about 1/g steps.
"""

from __future__ import annotations

import numpy as np

from octscan.types import FloatArray


def filter_normal(
    previous: FloatArray | None, measured: FloatArray, gain: float, step: int
) -> FloatArray:
    """m_f,k from m_f,k-1 (None at the first step) and the step's estimate m_k, both unit (3,).

    ``step`` is k, the number of estimates filtered before this one.
    """
    if not 0.0 < gain <= 1.0:
        raise ValueError("gain: needs 0 < gain <= 1")
    m = np.asarray(measured, dtype=float)
    g = max(gain, 1.0 / (step + 1))
    if previous is None or g == 1.0:
        return m / np.linalg.norm(m)
    mixed = (1.0 - g) * np.asarray(previous, dtype=float) + g * m
    norm = float(np.linalg.norm(mixed))
    if norm < 1e-9:  # opposite estimates: keep the newest
        return m / np.linalg.norm(m)
    return mixed / norm
