"""path.bscan_spacing_mm: the tracking B-scans at most that far apart on the tissue, measured.

The spacing is the distance on the tissue plane between the true lens positions of consecutive
tracking B-scans; a column of the along-path image (one per B-scan spacing) is a gap when no
B-scan lies within one B-scan spacing of its centre (scan/bscan_spacing.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.config import load_config
from octscan.scan.bscan_spacing import (
    arc_length_on_path,
    column_fill,
    on_tissue_spacings_mm,
    spacing_stats,
)
from octscan.scan.metrics import scan_metrics
from octscan.scan.path_check import dry_run_config
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan
from octscan.sim.table1 import table1_rows

CIRCLE_MM = 2 * math.pi * 30.0


def test_the_spacing_is_measured_on_the_tissue_plane():
    m = np.array([0.0, 0.0, 1.0])
    p = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.3], [0.1, 0.2, 0.3]])
    assert np.allclose(on_tissue_spacings_mm(p, m), [0.1, 0.2])  # the gap's change left out
    assert np.allclose(on_tissue_spacings_mm(p, None), [math.hypot(0.1, 0.3), 0.2])
    stats = spacing_stats(np.array([0.1] * 19 + [1.0]))
    assert stats["median"] == pytest.approx(0.1) and stats["max"] == pytest.approx(1.0)
    assert spacing_stats(np.zeros(0)) == {"median": None, "p95": None, "max": None}


def test_a_closed_path_s_start_and_end_are_told_apart_by_the_point_aimed_at():
    a = np.linspace(0.0, 2 * math.pi, 101)
    path = np.column_stack([10 * np.cos(a), 10 * np.sin(a), np.zeros_like(a)])
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    start = path[0] + [0.05, 0.0, 0.0]
    s = arc_length_on_path(np.array([start, start]), path, np.array([0.0, length]), 5.0)
    assert s[0] == pytest.approx(0.0, abs=1e-9) and s[1] == pytest.approx(length, abs=1e-9)


def test_columns_are_measured_filled_or_a_gap():
    s = np.array([0.05, 0.15, 0.25, 0.75])
    fill = column_fill(s, 1.0, 0.1, 0.1)
    # Columns 0-2 and 7 measured; 3 and 6 within 0.1 mm of a B-scan; 4 and 5 a gap.
    assert fill == {"columns": 10, "measured": 4, "filled": 3, "gaps": 3}
    assert column_fill(np.zeros(0), 1.0, 0.1, 0.1)["gaps"] == 10


@pytest.fixture(scope="module")
def circle() -> dict:
    # The default spacing of 0.1 mm. With the paper's eta_3 = -0.1 mm the model-mode contact
    # chatters (issue 16, item 4: contact lost after every other tracking step, a positioning
    # step to regain it): the budget is raised above the default 3000 to hold those steps.
    config = load_config(None, ["control.max_steps=4000"])
    assert config.path.bscan_spacing_mm == 0.1
    return scan_metrics(run_scan(build_scenario(config)))


def test_the_papers_circle_at_a_tenth_of_a_mm_has_its_bscans_within_it_and_no_gap(circle):
    m = circle
    assert m["done"] and m["path_coverage"] == 1.0
    assert m["bscan_spacing_mm_p95"] <= 0.1
    # An isolated step may move farther (a retraction of the contact hysteresis that loses the
    # contact, then the approach): within two spacings, and no column is left without a B-scan.
    assert m["bscan_spacing_mm_max"] <= 0.2
    assert m["bscan_columns_columns"] == math.ceil(CIRCLE_MM / 0.1 - 1e-9)
    assert m["bscan_columns_gaps"] == 0
    assert m["bscan_columns_measured"] >= 0.99 * m["bscan_columns_columns"]
    # A tracking step per sub-point: 188.5 mm at <= 0.095 mm.
    assert m["tracking_steps"] >= CIRCLE_MM / 0.095


def test_the_papers_setup_keeps_one_bscan_per_desired_point():
    m = scan_metrics(run_scan(build_scenario(load_config(None, ["path.bscan_spacing_mm=1.0"]))))
    assert m["done"] and m["tracking_steps"] == m["path_points"] - 1
    assert m["bscan_spacing_mm_median"] == pytest.approx(1.0, abs=0.02)
    assert m["bscan_columns_columns"] == math.ceil(CIRCLE_MM - 1e-9)


def test_table1_and_the_path_check_keep_the_papers_one_step_per_point():
    config = load_config(None)
    assert dry_run_config(config, 100, True).path.bscan_spacing_mm == config.path.spacing_mm
    row = table1_rows(config, seeds=1)[0]  # psi = 0: the circle, the paper's 189 tracking steps
    assert row["psi_deg"] == 0.0 and row["tracking_steps"] == row["path_points"] - 1
