"""Closed-loop scans on the kinematic simulation: the paper's circle and drawn polylines."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.scan.metrics import scan_metrics
from octscan.sim.runner import run_scan

POLYLINE = "path.image_points=[[200,150],[420,180],[450,330],[250,350]]"


def _q_and_dq(result):
    return result.q(), result.dq()


def test_the_circle_scan_covers_the_whole_path_in_contact(make_scenario):
    sc = make_scenario()
    result = run_scan(sc)
    m = scan_metrics(result)
    assert m["done"] and m["path_coverage"] == 1.0
    assert m["tracking_steps"] >= len(sc.path_axis_mm) - 1
    assert m["orientation_err_mean"] < 0.01
    assert m["joint_limit_violations"] == 0
    assert m["camera_travel_mm_max"] < 30.0


def test_the_first_steps_hold_the_first_point(make_scenario):
    result = run_scan(make_scenario())
    assert set(result.column("k")[:30]) == {0}
    assert set(result.column("mode")[:30]) == {"positioning"}
    # Initial positioning converges onto the first desired point (Fig. 4): in contact, on target.
    assert result.column("err3d_mm")[29] < 0.5


@pytest.mark.parametrize("normal", ["[0.3,-0.2,-0.93]", "[0.0,0.5,-0.866]", "[-0.3,0.3,-0.9]"])
def test_a_polyline_drawn_on_the_image_is_scanned_on_another_tissue(make_scenario, normal):
    sc = make_scenario("path.kind=image_polyline", POLYLINE, f"scene.normal={normal}")
    result = run_scan(sc)
    m = scan_metrics(result)
    assert m["path_coverage"] >= 0.99
    q, dq = _q_and_dq(result)
    lim = sc.controller.limits
    assert np.all(q >= lim.q_min) and np.all(q <= lim.q_max)
    assert np.all(np.abs(dq) <= lim.dq_max + 1e-12)
    # What the surgeon drew is what the probe follows: the path's first and last points project
    # back onto the drawn pixels in the initial image.
    first_px = sc.camera.project(sc.path_axis_mm[0])
    last_px = sc.camera.project(sc.path_axis_mm[-1])
    np.testing.assert_allclose(first_px, [200, 150], atol=1e-6)
    np.testing.assert_allclose(last_px, [250, 350], atol=1e-6)


def test_the_same_seed_gives_the_same_scan(make_scenario):
    a = scan_metrics(run_scan(make_scenario("sim.normal_noise_cone_deg=62", "sim.seed=4")))
    b = scan_metrics(run_scan(make_scenario("sim.normal_noise_cone_deg=62", "sim.seed=4")))
    for key in ("steps", "orientation_err_mean", "image_err_px_max", "err3d_mm_mean"):
        assert a[key] == b[key]


def test_model_errors_are_tolerated(make_scenario):
    """Backlash, a J_c mismatch and image noise: the loop still covers the path (Section VI-C)."""
    sc = make_scenario(
        "sim.backlash_bending_tendon_mm=0.05",
        "sim.backlash_endoscope_tendon_mm=0.02",
        "sim.jc_scale_error=1.15",
        "sim.jc_rotation_error_deg=8",
        "sim.image_noise_px=0.5",
    )
    m = scan_metrics(run_scan(sc))
    assert m["path_coverage"] >= 0.99
    assert m["image_err_px_mean"] < 5.0


def test_without_thresholds_the_point_advances_every_step(make_scenario):
    sc = make_scenario("control.use_thresholds=false")
    result = run_scan(sc)
    k = result.column("k")
    assert np.all(np.diff(k[30:]) == 1)
    assert len(k) == 30 + len(sc.path_axis_mm) - 1


@pytest.mark.parametrize(
    ("points", "rect", "edge"),
    [
        ("[[300,100],[300,300]]", "[40,150,600,440]", "top edge"),
        ("[[470,240],[250,240]]", "[40,40,400,440]", "right edge"),
    ],
)
def test_points_outside_the_visibility_rectangle_are_skipped_and_the_rest_is_scanned(
    make_scenario, points, rect, edge
):
    """A path drawn partly outside eq. (20)'s rectangle: the probe stays inside (within 1 px),
    the points whose desired position is outside are skipped and named, the points inside are
    reached within Algorithm 1's thresholds, and the scan completes."""
    sc = make_scenario(
        "path.kind=image_polyline",
        f"path.image_points={points}",
        f"control.visibility_rect_px={rect}",
    )
    result = run_scan(sc)
    m = scan_metrics(result)
    assert m["done"]
    assert m["visibility_excursion_px_max"] <= 1.0
    reason = f"outside the visibility rectangle ({edge})"
    assert m["points_skipped"] > 0 and m["skipped_reasons"] == {reason: m["points_skipped"]}
    assert m["skipped_stretches"] == [
        {"first": 0, "last": m["points_skipped"] - 1, "reason": reason}
    ]
    assert m["path_coverage_inside"] >= 0.99
    assert m["image_err_px_max"] < sc.thresholds.image_px
    # No step aimed at a skipped point.
    assert not set(result.column("k").tolist()) & set(result.skipped)


def test_the_default_rectangle_skips_no_point_of_the_circle(make_scenario):
    m = scan_metrics(run_scan(make_scenario()))
    assert m["points_skipped"] == 0 and m["skipped_reasons"] == {}
    assert m["path_coverage_inside"] == m["path_coverage"] == 1.0
