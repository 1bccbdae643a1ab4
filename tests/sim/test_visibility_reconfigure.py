"""The circle with a visibility rectangle that cuts it (issue 16, item 2; eq. 20).

Eq. (20) holds the probe at the edge; a lift-and-reconfigure (control/reconfigure.py) takes it
to the other branch of the inverse kinematics with the lens inside the whole way, and Algorithm
1 resumes: the scan completes, the probe never leaves the rectangle, the points inside are
scanned within the thresholds.
"""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.scan.edge_reconfigure import IMAGES_QP_MARGIN_PX, MODE_RECONFIGURE, qp_params
from octscan.scan.metrics import scan_metrics
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

CUTS = {
    "right edge 480": "[40,40,480,440]",
    "top edge 130": "[40,130,600,440]",
    "both": "[40,130,480,440]",
}


@pytest.mark.parametrize("rect", list(CUTS.values()), ids=list(CUTS))
def test_the_circle_cut_by_the_rectangle_completes_with_the_probe_inside(make_scenario, rect):
    sc = make_scenario(f"control.visibility_rect_px={rect}")
    result = run_scan(sc)
    m = scan_metrics(result)
    assert m["done"], m["stopped_by"]
    assert m["visibility_excursion_px_max"] <= 1.0
    assert m["path_coverage_inside"] >= 0.99
    # The points skipped count against the coverage of the whole path too.
    assert m["path_coverage"] >= 0.99
    # Each point covered was reached within Algorithm 1's thresholds (path_coverage); the image
    # error of every tracking step is within its threshold.
    assert m["image_err_px_max"] < sc.thresholds.image_px
    # It took a reconfiguration: the probe was held at the edge.
    assert m["reconfigurations"] >= 1
    # Every step, the reconfiguration's too, within dq_max and q in [q_min, q_max].
    assert m["joint_limit_violations"] == 0


def test_the_reconfiguration_lifts_off_and_keeps_the_lens_inside(make_scenario):
    sc = make_scenario(f"control.visibility_rect_px={CUTS['right edge 480']}")
    result = run_scan(sc)
    mode = result.column("mode")
    playing = mode == MODE_RECONFIGURE
    assert playing.any()
    u, v = result.column("s_u_px"), result.column("s_v_px")
    u0, v0, u1, v1 = sc.controller.visibility_rect_px
    assert np.all((u[playing] >= u0) & (u[playing] <= u1) & (v[playing] >= v0) & (v[playing] <= v1))
    # Off the tissue in the middle of the move, not dragged along it.
    gap = result.column("gap_mm")[playing]
    assert np.max(gap) >= 0.5 * sc.config.control.home_lift_mm
    # Algorithm 1 resumes after it: the last steps track.
    assert mode[-1] != MODE_RECONFIGURE


def test_without_the_reconfiguration_the_cut_circle_stalls_at_the_edge(make_scenario):
    sc = make_scenario(
        f"control.visibility_rect_px={CUTS['right edge 480']}",
        "control.visibility_reconfigure=false",
    )
    m = scan_metrics(run_scan(sc))
    assert not m["done"] and m["stopped_by"].startswith("stalled")
    assert "visibility" in m["stopped_by"]
    assert m["reconfigurations"] == 0 and m["path_coverage_inside"] < 0.9


def test_the_uncut_circle_makes_no_reconfiguration(make_scenario):
    m = scan_metrics(run_scan(make_scenario()))
    assert m["done"] and m["path_coverage"] == 1.0
    assert m["reconfigurations"] == 0 and m["reconfigure_steps"] == 0


def test_in_images_mode_eq_20_holds_the_registered_lens_inside_a_margin():
    rect = "control.visibility_rect_px=[40,40,480,440]"
    model = build_scenario(load_config(None, [rect]))
    images = build_scenario(load_config(None, [rect, "perception.mode=images"]))
    assert qp_params(model).visibility_rect_px == (40.0, 40.0, 480.0, 440.0)
    m = IMAGES_QP_MARGIN_PX
    assert qp_params(images).visibility_rect_px == (40 + m, 40 + m, 480 - m, 440 - m)
    # The metrics measure against the configured rectangle.
    assert images.controller.visibility_rect_px == (40.0, 40.0, 480.0, 440.0)


def test_in_images_mode_the_right_edge_cut_circle_completes_with_the_true_probe_inside(
    make_scenario,
):
    # The twin's images and its robot's model errors: the plan from the registered q, aimed by
    # the image; eq. (20) on the registered lens 5 px inside. Measured on the twin's truth.
    sc = make_scenario(f"control.visibility_rect_px={CUTS['right edge 480']}",
                       "perception.mode=images")  # fmt: skip
    m = scan_metrics(run_scan(sc))
    assert m["done"], m["stopped_by"]
    assert m["visibility_excursion_px_max"] <= 1.0
    assert m["path_coverage_inside"] >= 0.99
    assert m["reconfigurations"] >= 1
    assert m["image_err_px_max"] < sc.thresholds.image_px
    assert m["joint_limit_violations"] == 0
