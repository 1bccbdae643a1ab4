"""Invariants over random drawn paths, tissue normals and seeds (hypothesis).

Whatever the surgeon draws: no step leaves a joint range or exceeds a velocity limit, and the
probe, once inside the visibility rectangle, stays inside it (within 1 px, for the
linearization of eq. 20).
"""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from octscan.config import load_config
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

pixel = st.tuples(st.floats(90, 550), st.floats(90, 390))


@st.composite
def normals(draw):
    tilt = draw(st.floats(0.0, 0.6))
    azimuth = draw(st.floats(-np.pi, np.pi))
    return [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    points=st.lists(pixel, min_size=1, max_size=5),
    normal=normals(),
    seed=st.integers(0, 10_000),
    psi_deg=st.sampled_from([0.0, 33.0, 62.0]),
    thresholds=st.booleans(),
)
def test_limits_and_visibility_hold_on_any_drawn_path(points, normal, seed, psi_deg, thresholds):
    config = load_config(
        None,
        [
            "path.bscan_spacing_mm=1.0",  # the paper's: one step per point (tests/conftest.py)
            "path.kind=image_polyline",
            f"path.image_points={json.dumps([list(p) for p in points])}",
            f"scene.normal={json.dumps(normal)}",
            f"sim.seed={seed}",
            f"sim.normal_noise_cone_deg={psi_deg}",
            f"control.use_thresholds={'true' if thresholds else 'false'}",
            "control.max_steps=400",
        ],
    )
    sc = build_scenario(config)
    result = run_scan(sc)
    col = result.column
    q, dq = result.q(), result.dq()
    lim = sc.controller.limits
    assert np.all(q >= lim.q_min) and np.all(q <= lim.q_max)
    assert np.all(np.abs(dq) <= lim.dq_max)

    u0, v0, u1, v1 = sc.controller.visibility_rect_px
    s0 = sc.model.probe(sc.q_initial).s_ck_px
    if u0 <= s0[0] <= u1 and v0 <= s0[1] <= v1:
        u, v = col("s_u_px"), col("s_v_px")
        outside = np.maximum.reduce([u0 - u, u - u1, v0 - v, v - v1, np.zeros_like(u)])
        assert outside.max() <= 1.0
