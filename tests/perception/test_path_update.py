"""The desired image path updated for the camera's motion (Section VI-D), on the twin."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from octscan.kinematics.camera import PinholeCamera
from octscan.perception.board import BoardDetector, BoardObservation
from octscan.perception.path_update import PlanePath, intersect_plane, pixel_rays
from octscan.twin.endoscope_render import (
    EndoscopeScene,
    RenderSettings,
    default_scene,
    render_endoscope,
)
from octscan.world.tissue_board import board_pose_c0

INSTRUMENT = (-3.14159, 0.9, 55.0)
MOVES_MM = [(15, 0), (-15, 0), (0, 15), (0, -15), (15, 15), (-15, -15), (15, -15), (-15, 15)]
BUSY = RenderSettings(glints=True, noise_sigma_dn=3.0)


def drawn_path_px() -> np.ndarray:
    """(80, 2): an ellipse around the probe and a diagonal line, drawn on the board."""
    a = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    ellipse = np.column_stack([380.0 + 90.0 * np.cos(a), 230.0 + 70.0 * np.sin(a)])
    line = np.column_stack([np.linspace(230.0, 520.0, 20), np.linspace(150.0, 360.0, 20)])
    return np.vstack([ellipse, line])


def scene_at(q_xy: tuple[float, float], camera: PinholeCamera | None = None) -> EndoscopeScene:
    scene = default_scene(np.array([*INSTRUMENT, *q_xy]))
    return scene if camera is None else dataclasses.replace(scene, camera=camera)


def observe(detector: BoardDetector, scene: EndoscopeScene, settings: RenderSettings, seed: int):
    obs = detector.detect(render_endoscope(scene, settings, np.random.default_rng(seed)).image_bgr)
    assert obs.ok, obs.reason
    return obs


def true_path_c0_mm(scene: EndoscopeScene, uv_px: np.ndarray, offset_mm: float) -> np.ndarray:
    """The drawn pixels' rays of the TRUE camera meet the TRUE plane raised by offset: (K, 3)."""
    plane = scene.plane.offset(offset_mm)
    centre = scene.camera_position_c0_mm
    rays = np.array([scene.camera.ray(p) for p in uv_px])
    s = (plane.m @ (plane.point_mm - centre)) / (rays @ plane.m)
    return centre[None, :] + s[:, None] * rays


def true_pixels(scene: EndoscopeScene, points_c0_mm: np.ndarray) -> np.ndarray:
    return np.array([scene.camera.project(p - scene.camera_position_c0_mm) for p in points_c0_mm])


def path_errors_px(
    true_camera: PinholeCamera, calibrated: PinholeCamera, offset_mm: float,
    settings: RenderSettings,
) -> np.ndarray:  # fmt: skip
    """|in_image - true projection| (moves, K) [px]; drawn at q_xy = (0, 0), camera moved."""
    detector = BoardDetector(default_scene().board.charuco_board(), calibrated)
    drawing_scene = scene_at((0.0, 0.0), true_camera)
    uv = drawn_path_px()
    path = PlanePath(uv, observe(detector, drawing_scene, settings, 0), calibrated, offset_mm)
    points = true_path_c0_mm(drawing_scene, uv, offset_mm)
    errors = []
    for k, move in enumerate(MOVES_MM):
        scene = scene_at(move, true_camera)
        got = path.in_image(observe(detector, scene, settings, k + 1))
        errors.append(np.linalg.norm(got - true_pixels(scene, points), axis=1))
    return np.array(errors)


def report(name: str, err: np.ndarray) -> None:
    print(
        f"\n{name}: median {np.median(err):.3f} px, p90 {np.percentile(err, 90):.3f} px, "
        f"max {err.max():.3f} px over {err.size} points"
    )


# ------------------------------------------------------------------- the path follows the camera


@pytest.mark.parametrize("offset_mm", [0.0, 0.5])
@pytest.mark.parametrize("settings", [RenderSettings(), BUSY], ids=["clean", "glints+noise"])
def test_path_follows_the_camera_translation(offset_mm: float, settings: RenderSettings) -> None:
    camera = default_scene().camera
    err = path_errors_px(camera, camera, offset_mm, settings)
    report(f"path update, offset {offset_mm} mm, camera moved +-15 mm", err)
    # Measured: median 0.05-0.06 px, max 0.25-0.29 px.
    assert np.median(err) <= 0.25
    assert err.max() <= 1.0


@pytest.mark.parametrize("focal_ratio", [1.02, 0.98])
def test_path_update_tolerates_a_focal_length_error(focal_ratio: float) -> None:
    true_camera = default_scene().camera
    calibrated = dataclasses.replace(
        true_camera, fx_px=true_camera.fx_px * focal_ratio, fy_px=true_camera.fy_px * focal_ratio
    )
    err = path_errors_px(true_camera, calibrated, 0.5, RenderSettings())
    report(f"path update with the calibrated focal length x {focal_ratio}", err)
    # Both poses are biased alike (the board's depth scales with f), so the error mostly
    # cancels: measured median 0.07 px, max 0.4-0.6 px.
    assert np.median(err) <= 0.3
    assert err.max() <= 1.5


def test_the_path_moves_as_much_as_the_board() -> None:
    """The camera moves right/down by 15 mm: the path moves left/up by tens of pixels."""
    camera = default_scene().camera
    detector = BoardDetector(default_scene().board.charuco_board(), camera)
    uv = drawn_path_px()
    path = PlanePath(uv, observe(detector, scene_at((0.0, 0.0)), RenderSettings(), 0), camera)
    moved = path.in_image(observe(detector, scene_at((15.0, 15.0)), RenderSettings(), 1))
    shift = np.median(moved - uv, axis=0)
    assert shift[0] < -30 and shift[1] < -30


# --------------------------------------------------------------------- geometry, exact, no image


def synthetic_observation(R: np.ndarray, t: np.ndarray) -> BoardObservation:
    return BoardObservation(
        ok=True, reason="", m=-R[:, 2], R_cam_board=R, t_cam_board_mm=t,
        ids=np.zeros(0, np.int64), corners_px=np.zeros((0, 2)), reprojection_rms_px=0.0,
    )  # fmt: skip


def rotation(rvec: list[float]) -> np.ndarray:
    return np.asarray(cv2.Rodrigues(np.array(rvec, float))[0], dtype=float)


CAMERA = default_scene().camera
R_BOARD, T_BOARD = board_pose_c0(default_scene().board, default_scene().plane)


def test_homography_maps_the_drawn_pixels_onto_in_image() -> None:
    uv = drawn_path_px()
    drawing = synthetic_observation(R_BOARD, T_BOARD)
    path = PlanePath(uv, drawing, CAMERA, offset_mm=0.5)
    np.testing.assert_allclose(path.in_image(drawing), uv, atol=1e-9)
    np.testing.assert_allclose(path.homography(drawing), np.eye(3), atol=1e-12)
    Q = rotation([0.05, -0.1, 0.2])
    now = synthetic_observation(Q @ R_BOARD, Q @ T_BOARD + np.array([4.0, -6.0, 3.0]))
    H = path.homography(now)
    assert H[2, 2] == pytest.approx(1.0)
    mapped = cv2.perspectiveTransform(uv[None].astype(np.float64), H)[0]
    np.testing.assert_allclose(mapped, path.in_image(now), atol=1e-8)


def test_path_points_lie_on_the_raised_plane_and_under_their_pixels() -> None:
    uv = drawn_path_px()
    path = PlanePath(uv, synthetic_observation(R_BOARD, T_BOARD), CAMERA, offset_mm=0.5)
    assert path.points_board_mm.shape == (len(uv), 3)
    np.testing.assert_allclose(path.points_board_mm[:, 2], -0.5)
    # In F_c0 they are the rays of the pixels through the plane raised 0.5 mm along m.
    plane = default_scene().plane.offset(0.5)
    truth = true_path_c0_mm(default_scene(), uv, 0.5)
    points_c0 = path.points_board_mm @ R_BOARD.T + T_BOARD
    np.testing.assert_allclose(points_c0, truth, atol=1e-9)
    np.testing.assert_allclose((points_c0 - plane.point_mm) @ plane.m, 0.0, atol=1e-9)
    with pytest.raises(ValueError):
        path.points_board_mm[0, 0] = 0.0  # read-only


def test_a_rotating_camera_is_handled_exactly() -> None:
    """R changes too (the paper keeps it constant; we do not assume it)."""
    uv = drawn_path_px()
    path = PlanePath(uv, synthetic_observation(R_BOARD, T_BOARD), CAMERA, offset_mm=0.5)
    points_d = path.points_board_mm @ R_BOARD.T + T_BOARD  # in the drawing camera
    for k, rvec in enumerate([[0.0, 0.0, 0.3], [0.1, -0.05, 0.0], [-0.08, 0.12, -0.2]]):
        Q, c = rotation(rvec), np.array([3.0 * k, -2.0, 1.5 * k])  # X_now = Q X_d + c
        now = synthetic_observation(Q @ R_BOARD, Q @ T_BOARD + c)
        expected = np.array([CAMERA.project(Q @ p + c) for p in points_d])
        np.testing.assert_allclose(path.in_image(now), expected, atol=1e-9)
        np.testing.assert_allclose(path.points_cam_mm(now), points_d @ Q.T + c, atol=1e-9)


def test_points_behind_the_camera_give_nan() -> None:
    # The tissue is tilted about y: the right pixel sees it nearer than the left one.
    uv = np.array([[620.0, 240.0], [20.0, 240.0]])
    path = PlanePath(uv, synthetic_observation(R_BOARD, T_BOARD), CAMERA)
    depths = (path.points_board_mm @ R_BOARD.T + T_BOARD)[:, 2]
    assert depths[0] < depths[1] - 10.0
    # Move the camera forward between the two depths: the first point falls behind it.
    now = synthetic_observation(R_BOARD, T_BOARD - np.array([0.0, 0.0, depths.mean()]))
    got = path.in_image(now)
    assert np.all(np.isnan(got[0])) and np.all(np.isfinite(got[1]))


def test_intersect_plane_is_exact() -> None:
    rays = pixel_rays(CAMERA, drawn_path_px())
    m = -R_BOARD[:, 2]
    points = intersect_plane(rays, m, T_BOARD)
    np.testing.assert_allclose((points - T_BOARD) @ m, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cross(points, rays), 0.0, atol=1e-9)


# ------------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
    ("drawn", "message"),
    [
        (np.zeros((0, 2)), r"shape \(K, 2\)"),
        (np.zeros((3, 3)), r"shape \(K, 2\)"),
        (np.zeros(2), r"shape \(K, 2\)"),
        ([[1.0, 2.0], [3.0, np.nan]], r"drawn_px\[1\] is not finite"),
        ([["a", "b"]], "drawn_px must be"),
        # Tissue tilted 30 deg about y: rays left of u ~ -234 px run above its horizon.
        ([[320.0, 240.0], [100.0, 240.0], [-300.0, 240.0]], r"drawn_px\[2\]: its ray"),
    ],
)
def test_malformed_paths_raise_value_error(drawn: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlanePath(drawn, synthetic_observation(R_BOARD, T_BOARD), CAMERA)  # type: ignore[arg-type]


def test_poses_without_a_board_raise_value_error() -> None:
    missing = BoardObservation.not_found("no board corners found")
    with pytest.raises(ValueError, match="drawing: the board was not found"):
        PlanePath(drawn_path_px(), missing, CAMERA)
    path = PlanePath(drawn_path_px(), synthetic_observation(R_BOARD, T_BOARD), CAMERA)
    with pytest.raises(ValueError, match="now: the board was not found"):
        path.in_image(missing)
    with pytest.raises(ValueError, match="now: the board was not found"):
        path.homography(missing)


def test_bad_offsets_and_cameras_raise_value_error() -> None:
    drawing = synthetic_observation(R_BOARD, T_BOARD)
    with pytest.raises(ValueError, match="offset_mm must be finite"):
        PlanePath(drawn_path_px(), drawing, CAMERA, offset_mm=np.nan)
    with pytest.raises(ValueError, match="at or above the camera"):
        PlanePath(drawn_path_px(), drawing, CAMERA, offset_mm=200.0)
    with pytest.raises(ValueError, match="PinholeCamera"):
        PlanePath(drawn_path_px(), drawing, CAMERA.K)  # type: ignore[arg-type]
