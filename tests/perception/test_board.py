"""The tissue normal m from the ChArUco board (Section VI-C), on the twin's endoscope images."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import cv2
import numpy as np
import pytest

from octscan.perception.board import (
    BoardDetector,
    BoardDetectorSettings,
    BoardObservation,
    consistent_marker_indices,
)
from octscan.twin.endoscope_render import (
    LABEL_TISSUE,
    EndoscopeScene,
    RenderSettings,
    default_scene,
    render_endoscope,
)
from octscan.world.tissue_board import BoardSpec, board_pose_c0

# Instrument poses [alpha_rad, beta_rad, d_mm]: the default one (probe over the board's centre),
# side views, and bends that lay the instrument across different parts of the board.
INSTRUMENT_POSES = [
    (-3.14159, 0.9, 55.0), (-2.0, 1.8, 50.0), (0.25, 1.8, 50.0),
    (-1.0, 1.2, 45.0), (1.5, 1.5, 60.0), (-3.14159, 0.3, 40.0),
]  # fmt: skip
SETTINGS = [
    RenderSettings(), RenderSettings(glints=True),
    RenderSettings(noise_sigma_dn=3.0), RenderSettings(glints=True, noise_sigma_dn=2.0),
    RenderSettings(noise_sigma_dn=4.0), RenderSettings(glints=True, noise_sigma_dn=4.0),
]  # fmt: skip


def views(n: int, seed: int = 2021) -> list[tuple[EndoscopeScene, RenderSettings]]:
    """n seeded views: camera translations q_x, q_y in +-20 mm, instrument poses, settings."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        q_xy = rng.uniform(-20.0, 20.0, 2)
        q = np.array([*INSTRUMENT_POSES[k % len(INSTRUMENT_POSES)], *q_xy])
        out.append((default_scene(q), SETTINGS[(k + k // len(SETTINGS)) % len(SETTINGS)]))
    return out


def render(scene: EndoscopeScene, settings: RenderSettings, seed: int = 0) -> np.ndarray:
    return render_endoscope(scene, settings, np.random.default_rng(seed)).image_bgr


def detector_for(scene: EndoscopeScene, **settings: object) -> BoardDetector:
    return BoardDetector(
        scene.board.charuco_board(),
        scene.camera,
        BoardDetectorSettings(**settings),  # type: ignore[arg-type]
    )


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    )


def true_pose_ck(scene: EndoscopeScene) -> tuple[np.ndarray, np.ndarray]:
    """(R_ck_board, t_ck_board_mm): the camera only translates, so R is that of F_c0."""
    R, t = board_pose_c0(scene.board, scene.plane)
    return R, t - scene.camera_position_c0_mm


def board_covered_fraction(scene: EndoscopeScene, labels: np.ndarray) -> float:
    """Fraction of the board's image area (inside the frame) hidden by the instrument."""
    w, h = scene.board.size_mm
    R, t = true_pose_ck(scene)
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], float) @ R.T + t
    poly = np.array([scene.camera.project(p) for p in outline])
    mask = np.zeros(labels.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    inside = mask > 0
    hidden = np.count_nonzero(labels[inside] != LABEL_TISSUE)
    return float(hidden / max(int(np.count_nonzero(inside)), 1))


# --------------------------------------------------------------------------- the normal m


def test_normal_error_over_twin_views_is_below_two_degrees() -> None:
    scenes = views(24)
    detector = detector_for(scenes[0][0])
    normal_err, t_err, covered, n_corners = [], [], [], []
    for k, (scene, settings) in enumerate(scenes):
        frame = render_endoscope(scene, settings, np.random.default_rng(k))
        covered.append(board_covered_fraction(scene, frame.labels))
        obs = detector.detect(frame.image_bgr)
        if not obs.ok:
            normal_err.append(np.nan)
            continue
        # m points out of the tissue, towards the camera (at the origin of F_ck).
        assert float(obs.m @ (np.zeros(3) - obs.t_cam_board_mm)) > 0
        np.testing.assert_allclose(np.linalg.norm(obs.m), 1.0, atol=1e-9)
        np.testing.assert_allclose(obs.R_cam_board.T @ obs.R_cam_board, np.eye(3), atol=1e-9)
        normal_err.append(angle_deg(obs.m, scene.plane.m))  # F_ck has F_c0's orientation
        t_err.append(float(np.linalg.norm(obs.t_cam_board_mm - true_pose_ck(scene)[1])))
        n_corners.append(obs.n_corners)
    err = np.array(normal_err)
    found = np.isfinite(err)
    print(
        f"\nnormal error over {len(err)} views: detected {found.mean():.0%}, median "
        f"{np.median(err[found]):.3f} deg, p90 {np.percentile(err[found], 90):.3f} deg, max "
        f"{err[found].max():.3f} deg; board origin error median {np.median(t_err):.2f} mm, max "
        f"{max(t_err):.2f} mm; corners {min(n_corners)}..{max(n_corners)} of 48; instrument "
        f"over the board: {np.median(covered):.0%} median, {max(covered):.0%} max"
    )
    assert sum(c > 0.02 for c in covered) >= len(covered) // 2  # the board is partly hidden
    assert found.mean() >= 0.9
    assert np.median(err[found]) <= 2.0
    assert err[found].max() <= 1.0  # measured 0.27 deg
    assert np.median(t_err) <= 1.0  # measured 0.07 mm (max 0.17 mm) at ~90 mm


def test_pose_matches_the_true_board_pose_in_the_default_view() -> None:
    scene = default_scene()
    obs = detector_for(scene).detect(render(scene, RenderSettings()))
    assert obs.ok and obs.reason == ""
    R, t = true_pose_ck(scene)
    rotation_err_deg = np.degrees(np.linalg.norm(cv2.Rodrigues(obs.R_cam_board @ R.T)[0]))
    assert rotation_err_deg < 0.3
    assert np.linalg.norm(obs.t_cam_board_mm - t) < 0.5
    assert obs.reprojection_rms_px < 0.5
    assert obs.n_corners == len(obs.ids) == len(obs.corners_px) >= 20
    assert np.all(np.diff(obs.ids) > 0)  # ascending, unique
    # The detected corners are the projections of the board's corners with those ids.
    obj = np.asarray(scene.board.charuco_board().getChessboardCorners(), float)[obs.ids]
    expected = np.array([scene.camera.project(p) for p in obj @ R.T + t])
    assert np.median(np.linalg.norm(obs.corners_px - expected, axis=1)) < 0.3
    with pytest.raises(ValueError):
        obs.m[0] = 1.0  # read-only


def test_grey_and_bgr_images_give_the_same_pose() -> None:
    scene = default_scene()
    detector = detector_for(scene)
    image = render(scene, RenderSettings(glints=True, noise_sigma_dn=2.0))
    a = detector.detect(image)
    b = detector.detect(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    assert a.ok and b.ok
    np.testing.assert_allclose(a.R_cam_board, b.R_cam_board, atol=1e-12)
    np.testing.assert_array_equal(a.ids, b.ids)


# ------------------------------------------------------------------ misread markers, bad corners


def test_a_misread_marker_does_not_discard_the_board() -> None:
    """A glint makes a marker decode as its neighbour's id (17 twice in this frame).

    OpenCV's ``detectBoard`` then finds the board "built incorrectly" and returns no corner at
    all; dropping the marker that disagrees with the board's homography keeps the rest.
    """
    scene = default_scene(np.array([-3.14159, 0.9, 55.0, -15.0, 0.0]))
    image = render(scene, RenderSettings(glints=True, noise_sigma_dn=3.0), seed=2)
    plain = cv2.aruco.CharucoDetector(scene.board.charuco_board())
    _, plain_ids, _, marker_ids = plain.detectBoard(image)
    assert plain_ids is None  # what this test guards against
    assert np.count_nonzero(marker_ids.ravel() == 17) == 2
    obs = detector_for(scene).detect(image)
    assert obs.ok and obs.n_corners >= 30
    assert angle_deg(obs.m, scene.plane.m) < 0.3


def test_consistent_markers_drop_misread_and_misplaced_ones() -> None:
    board = default_scene().board.charuco_board()
    xy = np.array([np.asarray(c, float)[:, :2] for c in board.getObjPoints()])
    ids = np.asarray(board.getIds(), np.int64).ravel()
    H = np.array([[4.0, 0.5, 100.0], [-0.3, 3.5, 80.0], [1e-3, 2e-3, 1.0]])
    uv = np.asarray(cv2.perspectiveTransform(xy.reshape(1, -1, 2), H), float).reshape(-1, 4, 2)
    uv += np.random.default_rng(0).normal(0.0, 0.3, uv.shape)
    # A second copy of id 3 on marker 7's place, and marker 10 shifted by 8 px.
    ids_seen = np.concatenate([ids, [ids[3]]])
    uv_seen = np.concatenate([uv, uv[7:8]])
    uv_seen[10] += 8.0
    xy_seen = np.concatenate([xy, xy[3:4]])
    keep = consistent_marker_indices(ids_seen, uv_seen, xy_seen, 4.0)
    expected = [k for k in range(len(ids)) if k != 10]  # id 3's true copy kept, the false one not
    np.testing.assert_array_equal(keep, expected)
    # Both copies fit (two identical markers): the id is ambiguous, both are dropped.
    both = consistent_marker_indices(
        np.concatenate([ids, [ids[3]]]), np.concatenate([uv, uv[3:4]]),
        np.concatenate([xy, xy[3:4]]), 4.0,
    )  # fmt: skip
    assert 3 not in both and len(both) == len(ids) - 1


def test_a_corner_pulled_off_by_the_instrument_is_left_out_of_the_pose() -> None:
    scene = default_scene()
    detector = detector_for(scene)
    R, t = true_pose_ck(scene)
    ids = np.arange(48, dtype=np.int64)
    obj = detector.object_points_mm
    uv = np.array([scene.camera.project(p) for p in obj @ R.T + t])
    uv += np.random.default_rng(1).normal(0.0, 0.15, uv.shape)
    uv[20] += [4.0, -4.5]  # cornerSubPix drawn to an edge beside the corner: ~6 px
    obs = detector._pose(ids, uv)
    assert obs.ok and obs.n_outliers == 1 and 20 not in obs.ids
    assert angle_deg(obs.m, scene.plane.m) < 0.1
    assert obs.reprojection_rms_px < 0.3


# ------------------------------------------------------------------------- no board, bad frames


def _board_away() -> np.ndarray:
    scene = default_scene(board=BoardSpec(centre_offset_mm=(120.0, 100.0)))
    return render(scene, RenderSettings(glints=True, noise_sigma_dn=3.0))


@pytest.mark.parametrize(
    "make_image",
    [
        _board_away,
        lambda: np.zeros((480, 640, 3), np.uint8),
        lambda: np.full((480, 640, 3), 255, np.uint8),
        lambda: np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8),
        lambda: cv2.GaussianBlur(
            np.random.default_rng(1).integers(0, 256, (480, 640), dtype=np.uint8), (0, 0), 2.0
        ),
        # A plain chessboard: corners but no markers.
        lambda: np.kron(
            (np.indices((12, 16)).sum(axis=0) % 2 * 255).astype(np.uint8),
            np.ones((40, 40), np.uint8),
        ),  # fmt: skip
    ],
    ids=["board-away", "black", "white", "noise", "blurred-noise", "plain-chessboard"],
)
def test_no_board_gives_not_found_without_raising(make_image: Callable[[], np.ndarray]) -> None:
    obs = detector_for(default_scene()).detect(make_image())
    assert not obs.ok and obs.reason
    assert np.all(np.isnan(obs.m)) and np.all(np.isnan(obs.R_cam_board))
    assert np.isnan(obs.reprojection_rms_px)


def test_many_noise_frames_give_no_false_board() -> None:
    detector = detector_for(default_scene())
    rng = np.random.default_rng(5)
    for _ in range(30):
        sigma = rng.uniform(0.0, 3.0)
        image = rng.integers(0, 256, (480, 640), dtype=np.uint8)
        if sigma > 0.5:
            image = np.asarray(cv2.GaussianBlur(image, (0, 0), sigma), np.uint8)
        assert not detector.detect(image).ok


def test_few_corners_and_poor_fits_are_rejected() -> None:
    scene = default_scene()
    image = render(scene, RenderSettings())
    too_many = detector_for(scene, min_corners=49).detect(image)  # the board has 48
    assert not too_many.ok and "corners < 49" in too_many.reason
    assert too_many.n_corners >= 20  # what was found is kept for diagnosis
    strict = detector_for(scene, max_reprojection_rms_px=1e-3).detect(image)
    assert not strict.ok and "reprojection" in strict.reason
    # A wrong calibration (focal length halved) cannot fit the corners: rejected.
    wrong = dataclasses.replace(scene.camera, fx_px=160.0, fy_px=240.0)
    obs = BoardDetector(scene.board.charuco_board(), wrong).detect(image)
    assert not obs.ok and "reprojection" in obs.reason


def test_corners_on_one_line_are_rejected() -> None:
    detector = detector_for(default_scene())
    ids = np.arange(8, dtype=np.int64)  # the first row of 8 inner corners
    obj = detector.object_points_mm[ids]
    uv = 320.0 + 3.0 * obj[:, :2]
    obs = detector._pose(ids, uv)
    assert not obs.ok and "one line" in obs.reason


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((480, 640, 3), np.float32), "dtype uint8"),
        (np.zeros((480, 640, 4), np.uint8), "shape"),
        (np.zeros((240, 320, 3), np.uint8), "shape"),
        (np.zeros((640, 480, 3), np.uint8), "shape"),
        (np.zeros(480 * 640 * 3, np.uint8), "shape"),
        ([[0, 0], [0, 0]], "numpy array"),
    ],
)
def test_malformed_images_raise_value_error(image: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        detector_for(default_scene()).detect(image)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs",
    [{"min_corners": 3}, {"max_reprojection_rms_px": 0.0}, {"max_reprojection_rms_px": np.nan},
     {"min_spread_squares": -1.0}, {"corner_outlier_px": 0.0}, {"marker_outlier_px": np.inf}],
)  # fmt: skip
def test_invalid_settings_raise_value_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        BoardDetectorSettings(**kwargs)  # type: ignore[arg-type]


def test_invalid_detector_arguments_raise_value_error() -> None:
    scene = default_scene()
    with pytest.raises(ValueError, match="CharucoBoard"):
        BoardDetector(scene.board, scene.camera)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="PinholeCamera"):
        BoardDetector(scene.board.charuco_board(), scene.camera.K)  # type: ignore[arg-type]


def test_not_found_observation_is_well_formed() -> None:
    obs = BoardObservation.not_found("nothing")
    assert not obs.ok and obs.n_corners == 0 and obs.corners_px.shape == (0, 2)
