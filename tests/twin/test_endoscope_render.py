"""The endoscope renderer: board detection and pose, marker ground truth, occlusion, motion."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from octscan.kinematics.camera import PinholeCamera
from octscan.twin.endoscope_render import (
    LABEL_MARKER0,
    MARKER_HSV_RANGES,
    EndoscopeScene,
    RenderSettings,
    benchmark_render,
    contact_q,
    default_scene,
    render_endoscope,
    write_samples,
)
from octscan.world.scene import TissuePlane
from octscan.world.tissue_board import BoardSpec, board_corners_c0_mm, board_pose_c0

# Views where both markers are seen from the side, unoccluded (visible fraction > 0.95).
SIDE_VIEWS = [np.array([-2.0, 1.8, 50.0, 0.0, 0.0]), np.array([-1.0, 1.8, 50.0, 3.0, 3.0])]
BUSY = RenderSettings(glints=True, noise_sigma_dn=2.0)


def render(scene: EndoscopeScene, settings: RenderSettings | None = None, seed: int = 0):
    return render_endoscope(scene, settings or RenderSettings(), np.random.default_rng(seed))


def colour_mask(image: np.ndarray, k: int) -> np.ndarray:
    lo, hi = MARKER_HSV_RANGES[k]
    return cv2.inRange(cv2.cvtColor(image, cv2.COLOR_BGR2HSV), lo, hi)


def largest_blob_centroid(mask: np.ndarray) -> tuple[np.ndarray, int]:
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask)
    if n < 2:
        return np.full(2, np.nan), 0
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return centroids[best], int(stats[best, cv2.CC_STAT_AREA])


def detect_board(scene: EndoscopeScene, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    detector = cv2.aruco.CharucoDetector(scene.board.charuco_board())
    corners, ids, _, _ = detector.detectBoard(image)
    if ids is None:
        return np.zeros((0, 2)), np.zeros(0, int)
    return corners.reshape(-1, 2), ids.ravel()


def projected_corners(scene: EndoscopeScene) -> np.ndarray:
    pts = board_corners_c0_mm(scene.board, scene.plane) - scene.camera_position_c0_mm
    return np.array([scene.camera.project(p) for p in pts])


# ------------------------------------------------------------------------------------ the board


@pytest.mark.parametrize("settings", [RenderSettings(), BUSY], ids=["clean", "glints+noise"])
def test_board_detected_and_pnp_recovers_the_normal(settings: RenderSettings) -> None:
    scene = default_scene()
    corners, ids = detect_board(scene, render(scene, settings).image_bgr)
    assert len(ids) >= 20
    # The detected corners are where the board's geometry projects (sub-pixel texture mapping).
    err = np.linalg.norm(corners - projected_corners(scene)[ids], axis=1)
    assert np.median(err) < 0.3
    obj = np.asarray(scene.board.charuco_board().getChessboardCorners())[ids]
    ok, rvec, tvec = cv2.solvePnP(obj, corners, scene.camera.K, None)
    assert ok
    z_board = cv2.Rodrigues(rvec)[0][:, 2]  # into the tissue: -m
    angle = np.degrees(np.arccos(np.clip(-z_board @ scene.plane.m, -1.0, 1.0)))
    assert angle < 1.0
    R_true, t_true = board_pose_c0(scene.board, scene.plane)
    assert np.linalg.norm(tvec.ravel() - t_true) < 0.5  # camera at F_c0


def test_board_corners_follow_opencv_ids() -> None:
    board = BoardSpec(centre_offset_mm=(5.0, -3.0))
    plane = default_scene().plane
    R, t = board_pose_c0(board, plane)
    local = (board_corners_c0_mm(board, plane) - t) @ R
    np.testing.assert_allclose(local, board.charuco_board().getChessboardCorners(), atol=1e-9)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], -plane.m, atol=1e-12)
    # Its centre sits at the offset from where the optical axis meets the plane (0, 0, 90).
    u, v = plane.in_plane_axes()
    centre = t + R @ np.array([45.0, 35.0, 0.0])
    np.testing.assert_allclose(centre, np.array([0.0, 0.0, 90.0]) + 5.0 * u - 3.0 * v, atol=1e-9)


def test_board_moves_in_the_image_as_the_camera_translates() -> None:
    still = default_scene()
    moved = default_scene(np.array([*still.q_ins, 4.0, -3.0]))
    c0, ids0 = detect_board(still, render(still).image_bgr)
    c1, ids1 = detect_board(moved, render(moved).image_bgr)
    common, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
    assert len(common) >= 15
    shift = c1[i1] - c0[i0]
    expected = projected_corners(moved)[common] - projected_corners(still)[common]
    # The camera moved right and up: the board moves left and down, by ~10 px here.
    assert np.all(expected[:, 0] < -8) and np.all(expected[:, 1] > 5)
    assert np.median(np.linalg.norm(shift - expected, axis=1)) < 0.3
    # The instrument rides with the endoscope: it does not move in the image.
    np.testing.assert_allclose(render(moved).marker_uv_px, render(still).marker_uv_px)


# ---------------------------------------------------------------------------------- the markers


def test_marker_ground_truth_is_the_projection_of_the_true_model() -> None:
    base = default_scene()
    # A true camera unlike the calibrated one (the model's): the render must use the true one.
    true_cam = dataclasses.replace(base.camera, fx_px=335.0, fy_px=331.0, cx_px=322.0)
    scene = dataclasses.replace(base, camera=true_cam)
    frame = render(scene)
    lens = scene.model.instrument.lens_sigma_mm
    for k, sigma in enumerate([lens, lens - 25.0]):
        expected = true_cam.project(scene.model.point_ck(scene.q_ins, sigma)[0])
        np.testing.assert_allclose(frame.marker_uv_px[k], expected, atol=1e-9)
        np.testing.assert_allclose(
            frame.marker_ck_mm[k], scene.model.point_ck(scene.q_ins, sigma)[0]
        )
    np.testing.assert_allclose(frame.lens_uv_px, frame.marker_uv_px[0])
    assert not np.allclose(frame.marker_uv_px, render(base).marker_uv_px, atol=1.0)


@pytest.mark.parametrize("q", SIDE_VIEWS, ids=["side_view_a", "side_view_b"])
@pytest.mark.parametrize("settings", [RenderSettings(), BUSY], ids=["clean", "glints+noise"])
def test_marker_colours_are_found_at_the_true_positions(
    q: np.ndarray, settings: RenderSettings
) -> None:
    frame = render(default_scene(q), settings)
    assert np.all(frame.marker_visible_fraction > 0.95)
    for k in range(2):
        mask = colour_mask(frame.image_bgr, k)
        centroid, area = largest_blob_centroid(mask)
        assert area >= 20
        assert np.linalg.norm(centroid - frame.marker_uv_px[k]) < 1.5
        # Nothing else in the image has this colour: not the tissue, board, glints, the other
        # marker (the two are told apart).
        assert np.count_nonzero(mask) - area <= 3
        other = frame.marker_uv_px[1 - k]
        assert np.linalg.norm(centroid - other) > 20


def test_default_view_markers_are_partly_hidden_by_the_instrument_itself() -> None:
    # At q_initial the camera looks along the bending section: its near part hides much of
    # the collar (marker 1), and the probe leaving the sleeve hides part of marker 0.
    frame = render(default_scene())
    assert np.all(frame.marker_visible_fraction > 0.4)
    assert np.all(frame.marker_visible_fraction < 0.9)


def test_a_marker_below_the_tissue_is_not_drawn() -> None:
    q = contact_q(depth_below_mm=4.0)
    scene = default_scene(q)
    lens = scene.model.instrument.lens_sigma_mm
    t_c0 = scene.model.point_ck(scene.q_ins, lens)[0] + scene.camera_position_c0_mm
    assert scene.plane.signed_height_mm(t_c0) < -3.0
    frame = render(scene, BUSY)
    assert frame.marker_visible_fraction[0] == 0.0
    assert np.count_nonzero(frame.labels == LABEL_MARKER0) == 0
    assert np.count_nonzero(colour_mask(frame.image_bgr, 0)) == 0
    assert frame.marker_visible_fraction[1] > 0.3  # still above the surface
    # Just above the surface, the same marker is drawn.
    above = render(default_scene(contact_q(depth_below_mm=-1.0)), BUSY)
    assert above.marker_visible_fraction[0] > 0.5
    assert np.count_nonzero(colour_mask(above.image_bgr, 0)) > 10


def test_a_probe_pressed_into_the_tissue_loses_its_lower_part() -> None:
    touching = render(default_scene(contact_q(depth_below_mm=0.0)))
    pressed = render(default_scene(contact_q(depth_below_mm=0.6), penetration_mm=0.6))
    assert 0.0 < pressed.marker_visible_fraction[0] < touching.marker_visible_fraction[0]


@pytest.mark.parametrize("k", [0, 1])
def test_hidden_marker_is_fully_covered(k: int) -> None:
    q = SIDE_VIEWS[0]
    clear = render(default_scene(q), BUSY)
    frame = render(default_scene(q, hidden_markers=(k,)), BUSY)
    assert frame.marker_visible_fraction[k] == 0.0
    assert np.count_nonzero(colour_mask(frame.image_bgr, k)) == 0
    # The other marker is unaffected, and the truth still says where the hidden one is.
    assert frame.marker_visible_fraction[1 - k] == pytest.approx(
        clear.marker_visible_fraction[1 - k], abs=0.02
    )
    np.testing.assert_allclose(frame.marker_uv_px, clear.marker_uv_px)


@pytest.mark.parametrize("fraction", [0.3, 0.6])
def test_partial_occluder_covers_part_of_a_marker(fraction: float) -> None:
    scene = default_scene(SIDE_VIEWS[0])
    clear = render(scene)
    frame = render(scene, RenderSettings(occluder_marker=0, occluded_fraction=fraction))
    f = frame.marker_visible_fraction[0]
    assert 0.0 < f < 1.0
    assert f == pytest.approx(clear.marker_visible_fraction[0] * (1.0 - fraction), abs=0.2)
    shown = np.count_nonzero(colour_mask(frame.image_bgr, 0))
    assert 0 < shown < np.count_nonzero(colour_mask(clear.image_bgr, 0))
    assert frame.marker_visible_fraction[1] == pytest.approx(clear.marker_visible_fraction[1])


# ------------------------------------------------------------------------------ the frame itself


def test_frame_shapes_and_reproducibility() -> None:
    scene = default_scene()
    a, b = render(scene, BUSY, seed=3), render(scene, BUSY, seed=3)
    assert a.image_bgr.shape == (480, 640, 3) and a.image_bgr.dtype == np.uint8
    assert a.labels.shape == (480, 640)
    assert a.marker_uv_px.shape == (2, 2) and a.marker_visible_fraction.shape == (2,)
    np.testing.assert_array_equal(a.image_bgr, b.image_bgr)
    c = render(scene, BUSY, seed=4)  # other sensor noise, same scene
    diff = c.image_bgr.astype(int) - a.image_bgr.astype(int)
    assert 1.0 < diff.std() < 5.0


def test_image_looks_like_an_endoscope_view() -> None:
    image = render(default_scene()).image_bgr.astype(float)
    h, w = image.shape[:2]
    centre = image[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].mean()
    corners = np.mean([image[:40, :40].mean(), image[:40, -40:].mean(), image[-40:, -40:].mean()])
    assert corners < 0.6 * centre  # vignetting: dark edges
    tissue = image[60:120, 560:620].reshape(-1, 3).mean(axis=0)  # right of the board
    assert tissue[2] > tissue[1] + 30 and tissue[2] > tissue[0] + 30  # reddish mucosa


def test_write_samples(tmp_path: Path) -> None:
    paths = write_samples(tmp_path)
    assert [p.name for p in paths] == ["twin_endoscope.png", "twin_endoscope_glints_occlusion.png"]
    for p in paths:
        image = cv2.imread(str(p))
        assert image is not None and image.shape == (480, 640, 3)


def test_benchmark_reports_times() -> None:
    result = benchmark_render(4)
    assert result["n_frames"] == 4
    assert 0.0 < result["median_ms"] <= result["p99_ms"]


# ------------------------------------------------------------------------------------- validation


def _scene_with(**changes: object) -> EndoscopeScene:
    return dataclasses.replace(default_scene(), **changes)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "changes",
    [
        {"q_ins": np.zeros(2)},
        {"q_ins": np.array([0.0, np.nan, 50.0])},
        {"q_ins": np.array([0.0, 0.5, -1.0])},
        {"camera_position_c0_mm": np.array([0.0, 0.0])},
        {"camera_position_c0_mm": np.array([0.0, np.inf, 0.0])},
        {"camera_position_c0_mm": np.array([0.0, 0.0, 200.0])},  # inside the tissue
        {"plane": TissuePlane(m=np.array([0.0, 0.0, -2.0]), point_mm=np.array([0, 0, 90.0]))},
        {"plane": TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0, np.nan, 90]))},
        {"penetration_mm": -0.1},
        {"penetration_mm": float("nan")},
        {"hidden_markers": (2,)},
        {"camera": PinholeCamera(np.nan, 320.0, 319.5, 239.5, 640, 480)},
        {"camera": PinholeCamera(320.0, 320.0, 319.5, 239.5, 0, 480)},
    ],
)
def test_invalid_scenes_raise_value_error(changes: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        _scene_with(**changes)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"occluder_marker": 2},
        {"occluded_fraction": 0.0},
        {"occluded_fraction": 1.5},
        {"noise_sigma_dn": -1.0},
        {"noise_sigma_dn": float("nan")},
        {"exposure": 0.0},
        {"near_clip_mm": float("inf")},
        {"random_glint_count": -1},
    ],
)
def test_invalid_settings_raise_value_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        RenderSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs",
    [{"squares_x": 2}, {"square_mm": 0.0}, {"marker_mm": 12.0}, {"centre_offset_mm": (np.nan, 0)}],
)
def test_invalid_boards_raise_value_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        BoardSpec(**kwargs)  # type: ignore[arg-type]


def test_board_outside_the_texture_raises_value_error() -> None:
    scene = _scene_with(board=BoardSpec(centre_offset_mm=(400.0, 0.0)))
    with pytest.raises(ValueError, match="does not fit"):
        render(scene)


def test_rng_must_be_a_generator() -> None:
    with pytest.raises(TypeError):
        render_endoscope(default_scene(), RenderSettings(), 0)  # type: ignore[arg-type]
