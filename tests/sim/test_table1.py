"""Table I of the paper, reproduced on the kinematic simulation (10 seeds per row)."""

from __future__ import annotations

import pytest

from octscan.config import load_config
from octscan.sim.table1 import PAPER_TABLE1, table1_rows

KEYS = ("orientation_err", "image_err_px", "depth_err_mm", "err3d_mm")


@pytest.fixture(scope="module")
def rows() -> list[dict[str, float]]:
    return table1_rows(load_config(), seeds=10)


def test_every_scan_of_the_table_completes_its_path(rows):
    assert all(row["done_all"] for row in rows)
    # Coverage is judged on the true errors: with m disturbed, the controller cannot know that
    # its true orientation error exceeds e_o,t, so only the error-free row must cover it all.
    assert rows[0]["path_coverage"] >= 0.99


def test_without_normal_error_we_are_at_or_below_the_paper(rows):
    row = rows[0]
    assert row["psi_deg"] == 0.0
    for key in KEYS:
        # The paper reports 0.00 for the orientation; allow its rounding (< 0.005).
        paper = max(PAPER_TABLE1[0.0][f"{key}_mean"], 0.005)
        assert row[f"{key}_mean"] <= 1.1 * paper, key


@pytest.mark.parametrize("index", [1, 2, 3])
def test_with_normal_error_averages_within_1_5x_and_maxima_within_2x(rows, index):
    row = rows[index]
    paper = PAPER_TABLE1[row["psi_deg"]]
    for key in KEYS:
        assert row[f"{key}_mean"] <= 1.5 * paper[f"{key}_mean"], key
        assert row[f"{key}_max"] <= 2.0 * paper[f"{key}_max"], key


def test_a_larger_cone_degrades_the_orientation(rows):
    orientation = [row["orientation_err_mean"] for row in rows]
    assert orientation == sorted(orientation)
    assert orientation[-1] > 10 * orientation[0]
