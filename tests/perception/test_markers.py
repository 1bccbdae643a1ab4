"""The probe's markers found in the twin's endoscope frames and filtered (Section VI-A)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.config import load_config
from octscan.perception.marker_tracking import MarkerTracker, TrackerSettings
from octscan.perception.markers import MarkerDetections, MarkerDetectorSettings, detect_markers
from octscan.twin.endoscope_render import RenderSettings, default_scene, render_endoscope

SIDE_VIEWS = [(-2.0, 1.8, 50.0, 0.0, 0.0), (0.25, 1.8, 50.0, 5.0, -3.0), (-1.0, 1.2, 45.0, 0, 0)]


def _settings() -> MarkerDetectorSettings:
    mk = load_config(None).perception.markers
    return MarkerDetectorSettings(
        hsv_ranges=tuple(
            ((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])) for lo, hi in mk.hsv_ranges
        ),
        min_pixels=mk.min_pixels,
        search_radius_px=mk.search_radius_px,
    )


@pytest.mark.parametrize("q", SIDE_VIEWS)
@pytest.mark.parametrize(
    "render", [RenderSettings(), RenderSettings(glints=True, noise_sigma_dn=3)]
)
def test_both_markers_are_found_near_their_true_centres(q, render):
    frame = render_endoscope(default_scene(np.array(q)), render, np.random.default_rng(1))
    det = detect_markers(frame.image_bgr, _settings())
    assert det.found.all()
    err = np.linalg.norm(det.uv_px - frame.marker_uv_px, axis=1)
    # The centroid of the visible part of a sleeve, not its axis: a few px where it is partly
    # hidden by the instrument.
    assert err[0] < 2.0 and err[1] < 5.0, err


def test_a_hidden_marker_is_lost_and_the_other_still_found():
    q = np.array(SIDE_VIEWS[0])
    frame = render_endoscope(default_scene(q, hidden_markers=(0,)), RenderSettings(),
                             np.random.default_rng(0))  # fmt: skip
    det = detect_markers(frame.image_bgr, _settings())
    assert det.found.tolist() == [False, True]
    assert det.pixels[0] == 0


def test_the_search_window_keeps_a_far_prediction_from_finding_the_marker():
    frame = render_endoscope(default_scene(np.array(SIDE_VIEWS[0])), RenderSettings(),
                             np.random.default_rng(0))  # fmt: skip
    near = detect_markers(frame.image_bgr, _settings(), frame.marker_uv_px + 5.0)
    far = detect_markers(frame.image_bgr, _settings(), frame.marker_uv_px + 200.0)
    assert near.found.all()
    assert not far.found.any()


def test_bad_frames_are_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="uint8"):
        detect_markers(np.zeros((4, 4, 3), dtype=float), _settings())
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        detect_markers(np.zeros((4, 4), dtype=np.uint8), _settings())


def _tracker() -> MarkerTracker:
    return MarkerTracker(np.array([[100.0, 100.0], [200.0, 150.0]]),
                         TrackerSettings(detection_sigma_px=1.0, process_sigma_px=2.0))  # fmt: skip


def test_prediction_carries_a_lost_marker_on_the_model_alone():
    kf = _tracker()
    for _ in range(5):
        kf.predict(np.array([[3.0, -1.0], [0.0, 2.0]]))
        kf.update(MarkerDetections(np.full((2, 2), np.nan), np.zeros(2, int)))
    assert np.allclose(kf.uv_px(), [[115.0, 95.0], [200.0, 160.0]])
    state = kf.state(np.zeros(2, bool))
    assert state.frames_lost.tolist() == [5, 5]
    assert np.all(state.sigma_px > 4.0)  # grown by Q at each step without a detection


def test_a_detection_pulls_the_estimate_and_shrinks_its_uncertainty():
    kf = _tracker()
    kf.predict(np.zeros((2, 2)))
    before = kf.state(np.zeros(2, bool)).sigma_px
    updated = kf.update(MarkerDetections(np.array([[104.0, 100.0], [200.0, 150.0]]),
                                         np.array([30, 30])))  # fmt: skip
    assert updated.all()
    uv = kf.uv_px()
    assert 103.0 < uv[0, 0] < 104.0  # mostly the detection: R << P
    assert np.all(kf.state(updated).sigma_px < before)


def test_a_detection_far_outside_the_gate_is_refused():
    kf = _tracker()
    for _ in range(20):  # settle P
        kf.predict(np.zeros((2, 2)))
        kf.update(MarkerDetections(np.array([[100.0, 100.0], [200.0, 150.0]]), np.ones(2, int)))
    updated = kf.update(MarkerDetections(np.array([[180.0, 100.0], [200.0, 150.0]]),
                                         np.ones(2, int)))  # fmt: skip
    assert updated.tolist() == [False, True]
    assert kf.refused == 1
    assert np.allclose(kf.uv_px()[0], [100.0, 100.0], atol=0.5)


def test_the_perception_config_describes_the_twin_it_runs_on():
    from octscan.perception.estimator import charuco_board
    from octscan.twin.endoscope_render import DEFAULT_MARKERS, MARKER_HSV_RANGES
    from octscan.twin.simulator import MARKER_OFFSETS_FROM_LENS_MM
    from octscan.world.tissue_board import BoardSpec

    cfg = load_config(None)
    p = cfg.perception
    assert [[list(lo), list(hi)] for lo, hi in MARKER_HSV_RANGES] == p.markers.hsv_ranges
    assert list(MARKER_OFFSETS_FROM_LENS_MM) == p.markers.offsets_from_lens_mm
    assert [-m.centre_from_lens_mm for m in DEFAULT_MARKERS] == p.markers.offsets_from_lens_mm
    ours, twins = charuco_board(cfg), BoardSpec().charuco_board()
    assert ours.getChessboardSize() == twins.getChessboardSize()
    assert ours.getSquareLength() == twins.getSquareLength()
    assert ours.getMarkerLength() == twins.getMarkerLength()
    assert np.array_equal(ours.getDictionary().bytesList, twins.getDictionary().bytesList)
    assert p.oct.marker_thickness_mm == pytest.approx(0.08)  # the twin's BScanSettings default
