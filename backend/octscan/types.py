"""Array aliases used across octscan. Shapes are given in each function's docstring."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
"""A float64 array; its shape and units are documented where it is used."""
