"""Desired points outside the visibility rectangle (eq. 20): named by the edge, skipped by
Algorithm 1's progress with that reason, and the scan goes on with the next point."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.control.algorithm1 import Mode, ScanProgress, Thresholds
from octscan.control.limits.visibility import REASON_OUTSIDE, edges_crossed, outside_reason

RECT = (40.0, 130.0, 480.0, 440.0)
GOOD = (0.01, 1.0, True)
"""Errors within Algorithm 1's thresholds (line 14)."""


@pytest.mark.parametrize(
    ("point", "edges"),
    [
        ((300.0, 300.0), ()),
        ((480.0, 130.0), ()),  # on the rectangle: inside (eq. 19's bounds are inclusive)
        ((480.5, 300.0), ("right edge",)),
        ((39.0, 300.0), ("left edge",)),
        ((300.0, 129.0), ("top edge",)),
        ((300.0, 441.0), ("bottom edge",)),
        ((500.0, 100.0), ("right edge", "top edge")),
    ],
)
def test_a_point_is_outside_beyond_the_edges_it_crosses(point, edges):
    assert edges_crossed(np.array(point), RECT) == edges
    reason = outside_reason(np.array(point), RECT)
    if edges:
        assert reason == f"{REASON_OUTSIDE} ({', '.join(edges)})"
    else:
        assert reason == ""


def test_the_right_edge_reason_reads_as_the_issue_spells_it():
    assert outside_reason(np.array([490.0, 200.0]), RECT) == (
        "outside the visibility rectangle (right edge)"
    )


def test_a_skipped_point_is_not_reached_and_the_next_step_positions_on_the_next_point():
    progress = ScanProgress(5, Thresholds(), initial_steps=2)
    for _ in range(2):
        progress.finish_step(*GOOD)
    assert progress.k == 1 and progress.mode is Mode.TRACKING
    progress.skip("outside the visibility rectangle (right edge)")
    assert progress.k == 2
    assert progress.skipped == {1: "outside the visibility rectangle (right edge)"}
    assert not progress.reached[1]
    # The jump over a skipped point is no tracking step.
    assert progress.mode is Mode.POSITIONING
    progress.finish_step(*GOOD)
    assert progress.k == 3 and progress.mode is Mode.TRACKING


def test_skipping_the_last_points_ends_the_scan():
    progress = ScanProgress(3, Thresholds(), initial_steps=1)
    progress.finish_step(*GOOD)
    assert progress.k == 1
    progress.skip("outside the visibility rectangle (top edge)")
    progress.skip("outside the visibility rectangle (top edge)")
    assert progress.done and progress.mode is Mode.DONE
    assert progress.reached == [True, False, False]
    assert set(progress.skipped) == {1, 2}
    progress.skip("again")  # nothing left to skip
    assert set(progress.skipped) == {1, 2}


def test_without_thresholds_a_skip_also_moves_on():
    progress = ScanProgress(4, Thresholds(enabled=False), initial_steps=1)
    progress.skip("outside the visibility rectangle (left edge)")
    assert progress.k == 1 and progress.skipped == {
        0: "outside the visibility rectangle (left edge)"
    }
    progress.finish_step(*GOOD)
    assert progress.k == 2
