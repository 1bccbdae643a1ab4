"""Registration of the instrument model on the two markers (Section VI-A, eqs. 21-22)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.config import load_config
from octscan.perception.registration import Registrar, marker_sigmas_mm
from octscan.scan.scenario import build_scenario
from octscan.twin.simulator import TwinSimulator

POSES = [
    (-3.14159, 0.9, 55.0), (-2.0, 1.8, 50.0), (-0.68, 1.85, 78.9), (3.28, 1.22, 77.7),
    (0.5, 1.3, 70.0), (-1.0, 0.6, 60.0),
]  # fmt: skip


def _registrar(prior: bool, *overrides: str) -> tuple[Registrar, TwinSimulator]:
    cfg = load_config(None, ["perception.mode=images", "sim.tissue=penetrable",
                             "sim.backlash_bending_tendon_mm=0",
                             "sim.backlash_endoscope_tendon_mm=0", *overrides])  # fmt: skip
    sc = build_scenario(cfg)
    lim = sc.controller.limits
    reg = Registrar(
        sc.model,
        marker_sigmas_mm(sc.model, np.array(cfg.perception.markers.offsets_from_lens_mm)),
        lim.q_min[:3],
        lim.q_max[:3],
        iterations=20,
        damping_px2=1e-2,
        prior_sigma=np.array(cfg.perception.registration.prior_sigma) if prior else None,
    )
    return reg, TwinSimulator(cfg)


def _truth(twin: TwinSimulator, q_ins: tuple[float, float, float]):
    q = np.array([*q_ins, 0.0, 0.0])
    twin.robot.set_motors(twin.scenario.mapping.to_joints(q))
    return q, twin.truth()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))


@pytest.mark.parametrize("q_ins", POSES)
def test_with_an_exact_model_the_markers_give_back_q_ins(q_ins):
    reg, twin = _registrar(False, "sim.bending_length_error_mm=0", "sim.probe_length_error_mm=0")
    q, truth = _truth(twin, q_ins)
    start = q[:3] + np.array([0.08, -0.06, 1.5])  # the estimate before the step's images
    out = reg.register(start, truth.marker_uv_px.reshape(2, 2), np.ones(2))
    assert np.allclose(out.q_ins, q[:3], atol=1e-5)
    assert np.all(out.residual_px < 1e-4)


def test_the_encoders_prior_bounds_the_drift_that_length_errors_cause():
    # A 0.5 mm error on each instrument length: images alone fit the markers to 0.01 px with
    # the direction n off by up to ~20 deg (one camera barely sees bending traded for
    # insertion); with the encoders' prior the worst pose stays within a few degrees.
    errors = ("sim.bending_length_error_mm=0.5", "sim.probe_length_error_mm=0.5")
    worst = {}
    for prior in (False, True):
        reg, twin = _registrar(prior, *errors)
        angles = []
        for q_ins in POSES:
            q, truth = _truth(twin, q_ins)
            out = reg.register(q[:3], truth.marker_uv_px.reshape(2, 2), np.ones(2), q[:3])
            n = twin.scenario.model.probe(np.concatenate([out.q_ins, q[3:]])).n
            angles.append(_angle_deg(n, truth.R_c0_oct[:, 2]))
        worst[prior] = max(angles)
    assert worst[False] > 10.0
    assert worst[True] < 6.0


def test_a_joint_limit_bounds_the_estimate():
    reg, twin = _registrar(False, "sim.bending_length_error_mm=0", "sim.probe_length_error_mm=0")
    q, truth = _truth(twin, (-2.0, 1.8, 50.0))
    narrow = Registrar(reg.model, reg.sigma_mm, np.array([-4.71, -2.1, 0.0]),
                       np.array([6.28, 1.7, 100.0]), iterations=10)  # fmt: skip
    out = narrow.register(q[:3] - [0, 0.2, 0], truth.marker_uv_px.reshape(2, 2), np.ones(2))
    assert out.bounded
    assert out.q_ins[1] == pytest.approx(1.7, abs=1e-6)


def test_markers_it_cannot_use_are_refused():
    reg, _ = _registrar(False)
    with pytest.raises(ValueError, match="finite"):
        reg.register(np.array([-3.0, 0.9, 55.0]), np.full((2, 2), np.nan), np.ones(2))
    with pytest.raises(ValueError, match="prior_sigma"):
        Registrar(
            reg.model, reg.sigma_mm, reg.q_min, reg.q_max, prior_sigma=np.array([1.0, 0.0, 1.0])
        )
