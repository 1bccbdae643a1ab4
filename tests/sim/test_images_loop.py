"""The loop closed through the twin's images (Section VI), measured on the twin's ground truth.

With backlash, length and J_c errors on (the images-mode default), the paper's circle and an image
polyline are scanned with the thresholds of Section VI-C (e_o,t = 0.1, e_i,t = 10 px) and must
reach the paper's experimental accuracy: image error average <= 4.64 px and maximum <= 10 px over
the tracking steps, contact on >= 90 % of them, >= 99 % of the path covered, in at most twice the
steps of the same path in perception.mode model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from octscan.config import load_config
from octscan.scan.metrics import scan_metrics
from octscan.scan.result import ScanResult
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan
from octscan.world.model_errors import TWIN_MODEL_ERRORS, model_errors, true_camera

PAPER_IMAGE_ERR_MEAN_PX = 4.64
"""Section VI-D: average image error with the error thresholds."""
PAPER_IMAGE_ERR_MAX_PX = 10.0

PATHS = {
    "circle": (),
    "polyline": (
        "path.kind=image_polyline",
        "path.image_points=[[200, 300], [320, 200], [450, 280]]",
    ),
}


def _scan(*overrides: str) -> tuple[ScanResult, dict[str, Any]]:
    # The paper's setup: one step, one B-scan, per desired point (tests/conftest.py).
    result = run_scan(build_scenario(load_config(None, ["path.bscan_spacing_mm=1.0", *overrides])))
    return result, scan_metrics(result)


@pytest.fixture(scope="module", params=sorted(PATHS))
def scans(request: pytest.FixtureRequest) -> dict[str, Any]:
    path = PATHS[request.param]
    images, images_m = _scan("perception.mode=images", *path)
    _, model_m = _scan("perception.mode=model", *path)
    return {"name": request.param, "result": images, "images": images_m, "model": model_m}


def test_images_mode_runs_with_the_twins_model_errors_by_default():
    cfg = load_config(None, ["perception.mode=images"])
    assert model_errors(cfg) == TWIN_MODEL_ERRORS
    assert TWIN_MODEL_ERRORS.backlash_bending_tendon_mm > 0
    assert TWIN_MODEL_ERRORS.jc_scale_error != 1.0
    assert TWIN_MODEL_ERRORS.probe_length_error_mm != 0.0
    assert model_errors(load_config(None, ["perception.mode=model"])).jc_scale_error == 1.0


def test_the_scan_reaches_the_papers_experimental_accuracy(scans):
    m = scans["images"]
    assert m["done"], m["stopped_by"]
    assert m["tracking_steps"] > 50
    assert m["image_err_px_mean"] <= PAPER_IMAGE_ERR_MEAN_PX, m
    assert m["image_err_px_max"] <= PAPER_IMAGE_ERR_MAX_PX, m
    assert m["contact_ratio"] >= 0.9, m
    assert m["path_coverage"] >= 0.99, m


def test_in_at_most_twice_the_steps_of_model_mode(scans):
    assert scans["model"]["done"]
    assert scans["images"]["steps"] <= 2 * scans["model"]["steps"]


def test_errors_are_measured_on_the_twins_ground_truth(scans):
    r: ScanResult = scans["result"]
    cfg = r.scenario.config
    cam = true_camera(cfg)
    # The lens as the true camera sees it from where the camera really is...
    t = np.column_stack([r.column("t_x_mm"), r.column("t_y_mm"), r.column("t_z_mm")])
    camera = np.column_stack([r.column("true_qx_mm"), r.column("true_qy_mm"), np.zeros(len(t))])
    s = np.array([cam.project(p) for p in t - camera])
    assert np.allclose(s, np.column_stack([r.column("s_u_px"), r.column("s_v_px")]), atol=1e-6)
    # ...against the true desired point in the current image, not the controller's estimates.
    err = np.hypot(
        r.column("s_u_px") - r.column("pd_u_px"), r.column("s_v_px") - r.column("pd_v_px")
    )
    assert np.allclose(err, r.column("image_err_px"))
    # The estimates do differ from the truth: perception has errors of its own.
    assert np.nanmax(r.column("marker0_err_px")) > 0.1
    assert scans["images"]["probe_direction_err_deg_mean"] > 0.1


def test_perception_errors_are_reported(scans):
    m = scans["images"]
    assert m["perception_mode"] == "images"
    assert m["marker0_err_px_mean"] < 2.0
    assert m["normal_err_deg_median"] < 1.0
    assert m["path_err_px_mean"] < 1.0
    assert m["probe_direction_err_deg_max"] < 10.0
    assert m["contact_accuracy"] >= 0.95
    confusion = m["contact_confusion"]
    assert sum(sum(row.values()) for row in confusion.values()) == m["steps"]


def test_a_marker_hidden_ten_frames_mid_scan_is_recovered_within_ten_steps():
    r, m = _scan("perception.mode=images", "twin.render.hide_marker=0",
                 "twin.render.hide_from_frame=60", "twin.render.hide_frames=10")  # fmt: skip
    assert m["done"], m["stopped_by"]
    lost = r.column("marker0_frames_lost").astype(int)
    window = np.nonzero(lost > 0)[0]
    first = window[0]
    assert 80 <= first <= 120  # mid-scan: frame 60 at 30 Hz is step ~100 at 50 Hz
    assert lost[first : first + 25].max() >= 10  # really lost for the 10 frames
    back = first + int(np.nonzero(lost[first:] == 0)[0][0])  # first step it is seen again
    err = r.column("image_err_px")
    assert np.all(err[back : back + 10] < r.scenario.thresholds.image_px), err[back : back + 10]
    # The scan did go on while it was hidden: the desired point advanced.
    assert r.column("k")[back] > r.column("k")[first]


def test_the_same_loop_runs_through_a_bridge_over_zenoh():
    short = ("perception.mode=images", "control.max_steps=60")
    _, inproc = _scan(*short)
    _, bridged = _scan(*short, "sim.transport=bridge", "twin.time_mode=lockstep")
    assert bridged["transport"] == "bridge"
    assert bridged["steps"] == 60
    # Joint states reach the bridge client at 100 Hz, the in-process history at the joint rate:
    # the frames' latency compensation differs a little, the scans not by much.
    assert abs(bridged["image_err_px_mean"] - inproc["image_err_px_mean"]) < 1.0
    assert bridged["contact_accuracy"] >= 0.95


def test_with_the_board_on_its_own_thread_the_scan_holds_its_figures():
    r, m = _scan("perception.mode=images", "perception.board_worker=true")
    assert m["done"], m["stopped_by"]
    assert m["image_err_px_mean"] <= PAPER_IMAGE_ERR_MEAN_PX
    assert m["image_err_px_max"] <= PAPER_IMAGE_ERR_MAX_PX
    # The lock-step scan runs faster than real time, so how many steps old the worker's newest
    # pose is depends on the machine's scheduling: the coverage varies run to run (0.98-1.0).
    assert m["path_coverage"] >= 0.95
    assert m["normal_err_deg_median"] < 1.0
    # The board's results arrived through the worker, at most one per frame.
    boards = np.isfinite(r.column("board_ms").astype(float)).sum()
    assert 0.5 * m["steps"] * 30 / 50 <= boards <= m["steps"]


def test_a_joint_limit_holds_the_command_not_only_the_estimate():
    # Insertion capped at 58 mm: the scan needs more, the twin's servo clamps it, and the
    # registered estimate stays below the cap. The command (Algorithm 1, line 12) must stay
    # within it too: bounded around the estimate it wound up to 100.6 mm, 39 of 40 steps past.
    d_max_mm = 58.0
    r, _ = _scan("perception.mode=images", "control.max_steps=80",
                 f"robot.q_max=[6.28, 2.1, {d_max_mm}, 30.0, 30.0]")  # fmt: skip
    d_cmd = r.column("d_mm")
    assert d_cmd.max() >= d_max_mm - 0.5  # the limit was reached
    assert d_cmd.max() <= d_max_mm + 1e-6, d_cmd.max()
