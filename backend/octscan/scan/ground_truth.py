"""The probe as a twin's :class:`~octscan.bridge.messages.GroundTruth` message has it.

Shared by the twin over zenoh in ``sim run`` (:class:`~octscan.sim.bridge_plant.BridgePlant`)
and the service's live robot (:mod:`octscan.controller.live`), which uses a twin's ground truth
for the metrics only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from octscan.bridge.messages import GroundTruth
from octscan.kinematics.robot import ProbeKinematics
from octscan.scan.scenario import Scenario


def probe_from_truth(scenario: Scenario, t: GroundTruth) -> ProbeKinematics:
    """The probe as the twin's ground truth has it (the Jacobians of the model at q_true)."""
    R = np.asarray(t.probe_rotation_c0).reshape(3, 3)
    t_c0 = np.asarray(t.probe_position_c0_mm)
    t_ck = t_c0 - np.asarray(t.camera_position_c0_mm)
    return replace(
        scenario.model.probe(np.asarray(t.q_true)),
        t_c0_oct=t_c0,
        t_ck_oct=t_ck,
        n=R[:, 2].copy(),
        p_c0_px=scenario.camera.project(t_c0),
        s_ck_px=scenario.camera.project(t_ck),
    )
