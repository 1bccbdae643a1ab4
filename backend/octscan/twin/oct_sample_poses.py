"""Sample probe poses for the synthetic OCT B-scan: one per contact state (Section VI-B).

:func:`sample_poses` places the default config's probe at ``q_initial`` and a tissue plane at a
chosen gap d_OCT - r_out from the sheath [mm] (NO_OBJECT beyond the range, NEAR within it,
CONTACT at or below 0, with penetration). Poses are in F_c0 [mm]: the lens position
``t_c0_oct_mm``, the probe body frame ``R_c0_oct`` (columns x, y, z = n) and the plane (unit
normal m out of the tissue), as :func:`~octscan.twin.oct_bscan.synthesize_bscan` takes them.
They feed the PNG samples and the benchmark of :mod:`octscan.twin.oct_bscan`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray
from octscan.world.scene import TissuePlane


@dataclass(frozen=True)
class SamplePose:
    """A probe pose from the default robot (q_initial) and a tissue placed at a chosen gap."""

    name: str
    t_c0_oct_mm: FloatArray
    R_c0_oct: FloatArray
    plane: TissuePlane
    gap_mm: float


def sample_poses(
    gaps_mm: tuple[tuple[str, float], ...] = (
        ("no_object", 5.0),
        ("near", 1.2),
        ("contact", -0.15),
    ),
    tilt: float = 0.12,
) -> list[SamplePose]:
    """Poses of the default config's probe at q_initial, one per (name, gap) of ``gaps_mm``.

    The scene's normal is made nearly orthogonal to n (the paper's goal m . n = 0; ``tilt`` is
    n . m) and the plane is shifted along it to each gap.
    """
    from octscan.config import load_config
    from octscan.scan.scenario import camera_from_config, model_from_config

    config = load_config(None, [])
    model = model_from_config(config, camera_from_config(config))
    q = np.array(config.robot.q_initial)
    probe = model.probe(q)
    R = model.frame_ck(q[:3], model.instrument.lens_sigma_mm)
    n = R[:, 2]
    m0 = np.array(config.scene.normal)
    m = m0 - (m0 @ n) * n
    m /= np.linalg.norm(m)
    m = m * math.sqrt(1.0 - tilt * tilt) + tilt * n
    m /= np.linalg.norm(m)
    sin_nm = math.sqrt(1.0 - float(n @ m) ** 2)
    poses = []
    for name, gap in gaps_mm:
        h = (config.robot.sheath_radius_mm + gap) * sin_nm
        plane = TissuePlane(m=m, point_mm=probe.t_c0_oct - h * m)
        poses.append(SamplePose(name, probe.t_c0_oct.copy(), R, plane, gap))
    return poses


__all__ = ["SamplePose", "sample_poses"]
