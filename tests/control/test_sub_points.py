"""Sub-points: the desired point advances by at most path.bscan_spacing_mm between the paper's
desired points, under Algorithm 1's thresholds (control/sub_points.py)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.control.algorithm1 import Thresholds
from octscan.control.sub_points import (
    SUB_STEP_SHARE,
    SubPointProgress,
    desired_point,
    sub_steps,
)

LINE = np.array([[0.0, 0.0, 90.0], [1.0, 0.0, 90.0], [2.0, 0.0, 90.0], [2.5, 0.0, 90.0]])


def _walk(progress: SubPointProgress, held: bool = True) -> list[np.ndarray]:
    """The desired points of the steps until the scan is done, every step holding."""
    points = []
    for _ in range(1000):
        if progress.done:
            break
        points.append(desired_point(LINE, progress.k, progress.fraction))
        progress.finish_step(0.0, 0.0, held)
    return points


def test_segments_are_cut_into_equal_parts_of_at_most_the_share_of_b():
    parts = sub_steps(LINE, 0.1)
    assert parts.tolist() == [1, 11, 11, 6]  # ceil(1 / 0.095), ceil(0.5 / 0.095)
    lengths = np.linalg.norm(np.diff(LINE, axis=0), axis=1)
    assert np.all(lengths / parts[1:] <= SUB_STEP_SHARE * 0.1 + 1e-12)


def test_at_or_above_the_points_spacing_there_is_one_step_per_point_as_in_the_paper():
    assert sub_steps(LINE, 1.0).tolist() == [1, 1, 1, 1]
    assert sub_steps(LINE, 5.0).tolist() == [1, 1, 1, 1]
    with pytest.raises(ValueError, match="bscan_spacing_mm"):
        sub_steps(LINE, 0.0)


@pytest.mark.parametrize("enabled", [True, False])
def test_the_desired_point_walks_the_path_in_steps_of_at_most_b(enabled):
    progress = SubPointProgress(LINE, Thresholds(enabled=enabled), 3, 0.1)
    points = np.array(_walk(progress))
    assert progress.done and all(progress.reached)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 0.1
    # The initial positioning holds the first point, then every sub-point once, in order,
    # ending on the last point itself.
    assert np.allclose(points[:3], LINE[0]) and np.allclose(points[-1], LINE[-1])
    assert len(points) == 3 + 11 + 11 + 6
    assert np.all(np.diff(points[:, 0]) >= 0)


def test_a_point_is_reached_only_by_a_step_aimed_at_it():
    progress = SubPointProgress(LINE, Thresholds(), 1, 0.1)
    progress.finish_step(0.0, 0.0, True)  # the initial positioning, held at point 0
    assert progress.reached[0] and progress.k == 1 and not progress.at_point
    for _ in range(10):  # the ten sub-points short of point 1
        progress.finish_step(0.0, 0.0, True)
        assert not progress.reached[1]
    assert progress.k == 1 and progress.at_point
    progress.finish_step(0.0, 0.0, True)
    assert progress.reached[1] and progress.k == 2 and progress.j == 1


def test_a_step_off_the_thresholds_holds_the_sub_point():
    progress = SubPointProgress(LINE, Thresholds(), 1, 0.1)
    progress.finish_step(0.0, 0.0, True)
    progress.finish_step(0.0, 0.0, True)
    where = (progress.k, progress.j)
    progress.finish_step(0.0, 0.0, False)  # no contact: Algorithm 1, line 14 fails
    progress.finish_step(0.5, 0.0, True)  # orientation off
    assert (progress.k, progress.j) == where


def test_the_image_sub_point_lies_between_the_points_images():
    px = np.array([[100.0, 200.0], [110.0, 220.0]])
    assert np.allclose(desired_point(px, 1, 0.5), [105.0, 210.0])
    assert np.allclose(desired_point(px, 1, 1.0), px[1])
    assert np.allclose(desired_point(px, 0, 0.3), px[0])
