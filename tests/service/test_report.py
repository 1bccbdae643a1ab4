"""The scan report: along-path OCT image, coverage, error statistics, the report folder."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from octscan.config import load_config
from octscan.scan.report import (
    COVERED_BGR,
    UNCOVERED_BGR,
    TrackedBScan,
    along_path_image,
    coverage_image,
    covered_points,
    error_statistics,
    path_arc_length_mm,
    write_report,
)
from octscan.scan.result import ScanResult
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan
from octscan.twin.endoscope_render import RenderSettings, default_scene, render_endoscope
from octscan.twin.oct_bscan import BScanSettings, TissueLayer, synthesize_bscan
from octscan.twin.simulator import bscan_settings
from octscan.world.scene import TissuePlane

# A tissue whose first layer boundary is plain: a bright 0.4 mm layer on a dark one, little
# attenuation. Compressed by a penetration w it is 0.4 (1 - w / (w + 1.5)) mm thick.
TOP_LAYER_MM = 0.4
LAYERS = (TissueLayer("bright", TOP_LAYER_MM, -8.0, 0.5), TissueLayer("dark", math.inf, -30.0, 0.5))
PLANE = TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0.0, 0.0, 40.0]))
"""Tissue at z = 40 mm in F_c0, m towards the camera."""


@pytest.fixture(scope="module")
def settings() -> BScanSettings:
    return replace(bscan_settings(load_config(None)), layers=LAYERS)


def probe_frame(roll_rad: float) -> np.ndarray:
    """R_c0_oct with n = y of F_c0 (parallel to the tissue, m . n = 0), rolled about n."""
    x = np.array([math.cos(roll_rad), 0.0, math.sin(roll_rad)])
    n = np.array([0.0, 1.0, 0.0])
    return np.column_stack([x, np.cross(n, x), n])


def line_bscans(
    settings: BScanSettings,
    s_mm: np.ndarray,
    gap_mm: Any = -0.05,
    roll_rad: Any = 0.0,
    seed: int = 0,
) -> list[TrackedBScan]:
    """B-scans along the x axis over PLANE; gap_mm and roll_rad: numbers or functions of s."""
    rng = np.random.default_rng(seed)
    out = []
    for i, s in enumerate(s_mm):
        gap = gap_mm(s) if callable(gap_mm) else gap_mm
        roll = roll_rad(s) if callable(roll_rad) else roll_rad
        lens = np.array([s, 0.0, 40.0 - settings.sheath_outer_radius_mm - gap])
        R = probe_frame(roll)
        b = synthesize_bscan(lens, R, PLANE, settings, rng)
        out.append(
            TrackedBScan(
                polar=b.polar,
                start_radius_mm=settings.sheath_inner_radius_mm,
                depth_pixel_mm=settings.depth_pixel_mm,
                k=i,
                s_mm=float(s),
                q=np.array([0.1, 0.2, 30.0 + s, 0.0, 0.0]),
                lens_c0_mm=lens,
                n=R[:, 2],
                time_s=0.02 * i,
                contact_state=int(b.contact_state),
            )
        )
    return out


def boundary_rows(image: np.ndarray, skip_rows: int) -> np.ndarray:
    """Per column, the row of the strongest fall of grey (bright layer -> dark) below skip_rows."""
    smooth = gaussian_filter1d(image.astype(float), 2.0, axis=0)
    return np.argmin(np.diff(smooth, axis=0)[skip_rows:], axis=0) + skip_rows


def along(bscans: list[TrackedBScan], settings: BScanSettings, **kw: Any):
    return along_path_image(bscans, sheath_outer_radius_mm=settings.sheath_outer_radius_mm, **kw)


# --------------------------------------------------------------------------------------------
# Along-path image.


def test_flattened_first_boundary_is_flat_over_flat_tissue_in_contact(settings) -> None:
    # The probe rolls along the path, so the A-line beneath it changes from column to column.
    s = np.arange(0.0, 10.0 + 1e-9, 0.1)
    bscans = line_bscans(settings, s, gap_mm=-0.05, roll_rad=lambda s: 0.4 * math.sin(s))
    img = along(bscans, settings, spacing_mm=0.1)
    assert img.flattened.shape[1] == round(10.0 / 0.1)
    rows = boundary_rows(img.flattened, skip_rows=5)
    assert rows.std() < 2.0
    w = 0.05
    expected = TOP_LAYER_MM * (1.0 - w / (w + settings.compression_depth_mm))
    assert abs(rows.mean() * img.depth_pixel_mm - expected) < 3 * img.depth_pixel_mm
    assert img.gaps == []
    # The columns are the A-lines beneath the probe: towards -m in the imaging plane.
    for tag in img.columns:
        R = probe_frame(0.4 * math.sin(tag["bscan_s_mm"]))
        phi0 = math.atan2(-(PLANE.m @ R[:, 1]), -(PLANE.m @ R[:, 0])) % (2 * math.pi)
        expected_aline = phi0 / (2 * math.pi) * settings.a_lines
        off = (tag["a_line"] - expected_aline + settings.a_lines / 2) % settings.a_lines
        assert abs(off - settings.a_lines / 2) <= 2.0


def test_flattening_takes_out_the_gap_the_unflattened_image_keeps(settings) -> None:
    def gap(s: float) -> float:
        return 0.05 + 0.1 * s  # NEAR all along, 0.05 -> 0.65 mm

    s = np.arange(0.0, 6.0 + 1e-9, 0.1)
    img = along(line_bscans(settings, s, gap_mm=gap), settings, spacing_mm=0.1)
    assert {c["contact_state"] for c in img.columns} == {2}
    flat = boundary_rows(img.flattened, skip_rows=5)
    assert flat.std() < 2.0
    assert abs(flat.mean() * img.depth_pixel_mm - TOP_LAYER_MM) < 3 * img.depth_pixel_mm
    band = settings.h_s_px + settings.h_m_px
    raw = boundary_rows(img.unflattened, skip_rows=int(band) + 5)
    centres = np.array([c["s_mm"] for c in img.columns])
    expected = band + (np.vectorize(gap)(centres) + TOP_LAYER_MM) / img.depth_pixel_mm
    assert np.abs(raw - expected).max() < 4.0  # follows the gap: 45 rows over the path


def test_columns_are_placed_by_arc_length_and_a_missing_stretch_is_a_gap(settings) -> None:
    s = np.concatenate([np.arange(0.0, 3.0 + 1e-9, 0.1), np.arange(5.0, 8.0 + 1e-9, 0.1)])
    bscans = line_bscans(settings, s)
    order = np.random.default_rng(3).permutation(len(bscans))
    img = along([bscans[i] for i in order], settings, spacing_mm=0.1, max_gap_mm=0.4)
    assert img.flattened.shape[1] == 80
    assert len(img.gaps) == 1
    g = img.gaps[0]
    assert (g["s_from_mm"], g["s_to_mm"]) == pytest.approx((3.0, 5.0))
    lo, hi = int(g["column_from"]), int(g["column_to"])
    # Columns within max_gap / 2 of a B-scan are filled with the nearest one, the rest is black.
    assert (lo, hi) == (32, 47)  # centres 3.25 .. 4.75 mm
    assert not img.flattened[:, lo : hi + 1].any()
    assert not img.unflattened[:, lo : hi + 1].any()
    assert img.flattened[:, :lo].mean(axis=0).min() > 20
    assert img.flattened[:, hi + 1 :].mean(axis=0).min() > 20
    assert {c["fill"] for c in img.columns[lo : hi + 1]} == {"gap"}
    assert img.columns[31]["fill"] == "nearest" and img.columns[31]["bscan_s_mm"] == 3.0
    # B-scans land where their s says, whatever the order they came in.
    for tag in img.columns:
        if tag["fill"] == "measured":
            assert abs(tag["bscan_s_mm"] - tag["s_mm"]) <= 0.05 + 1e-9
    # With the whole path as the range, the missing end is a gap up to the path's end.
    img2 = along(bscans, settings, spacing_mm=0.1, s_range_mm=(0.0, 10.0))
    assert img2.flattened.shape[1] == 100
    assert img2.gaps[-1]["s_to_mm"] == pytest.approx(10.0)


def test_column_tags_carry_k_s_pose_time_and_state(settings) -> None:
    bscans = line_bscans(settings, np.arange(0.0, 1.0 + 1e-9, 0.1))
    img = along(bscans, settings, spacing_mm=0.1)
    json.dumps(img.columns, allow_nan=False)
    for tag in img.columns:
        b = bscans[tag["k"]]
        assert tag["k"] in tag["bscans"]
        assert tag["bscan_s_mm"] == pytest.approx(b.s_mm)
        assert tag["q"] == pytest.approx(b.q.tolist())
        assert tag["lens_c0_mm"] == pytest.approx(b.lens_c0_mm.tolist())
        assert tag["n"] == pytest.approx([0.0, 1.0, 0.0])
        assert tag["time_s"] == pytest.approx(b.time_s)
        assert tag["contact_state"] == 3 and tag["detected_state"] == 3
    # The last B-scan (s = 1.0 mm, at the end of the range) shares the last bin: averaged.
    assert img.columns[-1]["bscans"] == [9, 10]


def test_no_tissue_gives_no_column(settings) -> None:
    s = np.arange(0.0, 2.0 + 1e-9, 0.1)
    bscans = line_bscans(settings, s, gap_mm=lambda s: 5.0 if 0.8 < s < 1.4 else -0.05)
    img = along(bscans, settings, spacing_mm=0.1, max_gap_mm=0.2)
    assert {b["reason"] for b in img.skipped} == {"no tissue seen (state I)"}
    assert len(img.skipped) == 5
    assert [(g["s_from_mm"], g["s_to_mm"]) for g in img.gaps] == [pytest.approx((0.8, 1.4))]


def test_a_running_scans_image_from_its_column_cache_is_the_image_built_afresh(
    settings, monkeypatch
) -> None:
    """The live image grows with the scan; each B-scan's contact is detected once, not per call."""
    import octscan.scan.report as report

    s = np.arange(0.0, 3.0 + 1e-9, 0.1)
    bscans = line_bscans(settings, s, gap_mm=lambda s: 5.0 if 1.2 < s < 1.6 else -0.05)
    detections = []
    detect = report.detect_contact
    monkeypatch.setattr(report, "detect_contact", lambda *a: detections.append(1) or detect(*a))
    cache: dict[int, Any] = {}
    for n in (5, 17, len(bscans)):  # the console's polls as the scan goes on
        cached = along(bscans[:n], settings, spacing_mm=0.1, max_gap_mm=0.2, column_cache=cache)
        fresh = along(bscans[:n], settings, spacing_mm=0.1, max_gap_mm=0.2)
        np.testing.assert_array_equal(cached.flattened, fresh.flattened)
        np.testing.assert_array_equal(cached.unflattened, fresh.unflattened)
        assert cached.columns == fresh.columns and cached.skipped == fresh.skipped
    # Afresh: 5 + 17 + 31 detections; from the cache each B-scan's once.
    assert len(detections) == 2 * len(bscans) + 5 + 17


# --------------------------------------------------------------------------------------------
# Coverage and statistics.


def test_coverage_colours_covered_and_uncovered_points() -> None:
    frame = np.full((120, 160, 3), 90, dtype=np.uint8)
    pts = np.array([[20.0, 20.0], [60.0, 30.0], [100.0, 60.0], [140.0, 100.0]])
    covered = np.array([True, False, True, False])
    img = coverage_image(frame, pts, covered, (5.0, 5.0, 150.0, 110.0))
    for (u, v), c in zip(pts.astype(int), covered, strict=True):
        assert tuple(img[v, u]) == (COVERED_BGR if c else UNCOVERED_BGR)
    assert tuple(img[5, 80]) != (90, 90, 90)  # the visibility rectangle
    assert (frame == 90).all()  # the input is untouched


def timeline_of(rows: list[tuple]) -> dict[str, list]:
    names = ("step", "mode", "k", "contact_state", "orientation_err", "image_err_px",
             "depth_err_mm", "err3d_mm")  # fmt: skip
    return {n: [r[i] for r in rows] for i, n in enumerate(names)}


NAN = math.nan
KNOWN = timeline_of([
    (0, "positioning", 0, 1, 0.9, 50.0, 5.0, 9.0),
    (1, "tracking", 0, 3, 0.02, 2.0, NAN, NAN),
    (2, "tracking", 1, 3, 0.04, 4.0, NAN, NAN),
    (3, "positioning", 1, 2, 0.5, 30.0, NAN, NAN),
    (4, "tracking", 1, 2, 0.12, 6.0, NAN, NAN),
    (5, "tracking", 2, 3, NAN, 8.0, NAN, NAN),
])  # fmt: skip


def test_statistics_of_known_inputs() -> None:
    st = error_statistics(KNOWN, (0.1, 10.0))
    assert (st["steps"], st["tracking_steps"]) == (6, 4)
    o = st["errors"]["orientation_err"]
    # Tracking steps only, NaN ignored: 0.02, 0.04, 0.12; p95 = 0.04 + 0.9 (0.12 - 0.04).
    assert o["n"] == 3
    assert o["mean"] == pytest.approx(0.06)
    assert o["max"] == pytest.approx(0.12)
    assert o["p95"] == pytest.approx(0.112)
    i = st["errors"]["image_err_px"]  # 2, 4, 6, 8: p95 = 6 + 0.85 * 2
    assert (i["n"], i["mean"], i["max"], i["p95"]) == (4, 5.0, 8.0, pytest.approx(7.7))
    assert i["threshold"] == 10.0
    # depth_err_mm is 5.0 only on a positioning step: unknown over tracking.
    assert st["errors"]["depth_err_mm"] == {
        "n": 0, "mean": None, "max": None, "p95": None, "unit": "mm",
    }  # fmt: skip
    assert st["contact_ratio"] == pytest.approx(3 / 4)
    assert st["within_thresholds_ratio"] == pytest.approx(2 / 4)  # steps 1, 2 (5: e_o unknown)
    np.testing.assert_array_equal(covered_points(KNOWN, 4, (0.1, 10.0)), [1, 1, 0, 0])


@pytest.fixture(scope="module")
def scan() -> ScanResult:
    cfg = load_config(None, ["perception.mode=images", "control.max_steps=120"])
    return run_scan(build_scenario(cfg))


def test_statistics_of_a_scan_on_the_twin(scan: ScanResult) -> None:
    tl = scan.timeline
    st = error_statistics(tl, (0.1, 10.0))
    tracking = np.array(tl["mode"]) == "tracking"
    assert 0 < st["tracking_steps"] == tracking.sum() < st["steps"] == 120
    e = np.array(tl["err3d_mm"])[tracking]
    assert st["errors"]["err3d_mm"]["mean"] == pytest.approx(e.mean())
    assert st["errors"]["err3d_mm"]["max"] == pytest.approx(e.max())
    assert st["errors"]["image_err_px"]["max"] < 10.0  # tracking follows steps within e_i,t
    assert st["contact_ratio"] > 0.5


# --------------------------------------------------------------------------------------------
# The report folder.


def scan_bscans(scan: ScanResult, settings: BScanSettings) -> list[TrackedBScan]:
    """B-scans the twin's probe would have taken at the tracking steps of the scan."""
    tl = scan.timeline
    sc = scan.scenario
    s_of_k = path_arc_length_mm(sc.path_surface_mm)
    rng = np.random.default_rng(1)
    out = []
    for i in np.flatnonzero(np.array(tl["mode"]) == "tracking"):
        lens = np.array([tl[c][i] for c in ("t_x_mm", "t_y_mm", "t_z_mm")])
        n = np.array([tl[c][i] for c in ("n_x", "n_y", "n_z")])
        x = np.cross(n, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(n, x), n])
        b = synthesize_bscan(lens, R, sc.plane, settings, rng)
        q = [tl[c][i] for c in ("alpha_rad", "beta_rad", "d_mm", "qx_mm", "qy_mm")]
        k = int(tl["k"][i])
        out.append(
            TrackedBScan(b.polar, settings.sheath_inner_radius_mm, settings.depth_pixel_mm, k,
                         float(s_of_k[k]), np.array(q), lens, n, 0.02 * i, int(b.contact_state))
        )  # fmt: skip
    return out


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    return render_endoscope(default_scene(), RenderSettings(), np.random.default_rng(0)).image_bgr


def report_inputs(scan: ScanResult, frame: np.ndarray) -> dict[str, Any]:
    sc = scan.scenario
    drawn = np.array([sc.camera.project(p) for p in sc.path_axis_mm])
    th = (sc.thresholds.orientation, sc.thresholds.image_px)
    return {
        "title": "twin scan <test>",
        "frame_bgr": frame,
        "drawn_px": drawn,
        "covered": covered_points(scan.timeline, len(drawn), th),
        "timeline": scan.timeline,
        "visibility_rect_px": sc.controller.visibility_rect_px,
        "thresholds": th,
        "metadata": {"config": "default", "max_steps": 120},
    }


def test_write_report_writes_a_self_contained_folder(tmp_path, scan, frame) -> None:
    settings = bscan_settings(load_config(None))
    bscans = scan_bscans(scan, settings)
    inputs = report_inputs(scan, frame)
    files = write_report(tmp_path / "r", bscans=bscans, max_gap_mm=1.5, **inputs)
    for key in ("html", "json", "along_path_png", "coverage_png", "errors_png", "contact_png",
                "along_path_columns", "along_path_flattened_raw"):  # fmt: skip
        assert files[key].is_file() and files[key].parent == tmp_path / "r", key
    report = json.loads(files["json"].read_text())
    expected = json.loads(json.dumps(error_statistics(scan.timeline, inputs["thresholds"])))
    stats = report["statistics"]
    assert {k: stats[k] for k in expected} == expected
    assert stats["coverage"]["covered"] == int(inputs["covered"].sum()) > 0
    assert report["metadata"] == inputs["metadata"]
    assert report["along_path"]["bscans"] == len(bscans)
    assert all((tmp_path / "r" / name).is_file() for name in report["files"].values())
    page = files["html"].read_text()
    refs = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert "along_path.png" in refs and "coverage.png" in refs
    assert all((tmp_path / "r" / ref).is_file() for ref in refs)
    assert "twin scan &lt;test&gt;" in page
    columns = json.loads(files["along_path_columns"].read_text())
    assert len(columns["columns"]) == report["along_path"]["columns"]


def test_the_report_gives_the_bscans_spacing_and_counts_the_columns_by_fill(
    tmp_path, scan, frame, settings
) -> None:
    # B-scans 0.1 mm apart at the columns' centres, with a 0.6 mm step at s = 2.95 -> 3.55.
    s = np.round(np.concatenate([np.arange(30), np.arange(35, 50)]) * 0.1 + 0.05, 6)
    bscans = line_bscans(settings, s, gap_mm=-0.05)
    files = write_report(tmp_path, bscans=bscans, spacing_mm=0.1, max_gap_mm=0.2,
                         s_range_mm=(0.0, 5.0), tissue_normal=PLANE.m,
                         **report_inputs(scan, frame))  # fmt: skip
    b = json.loads(files["json"].read_text())["statistics"]["bscan_spacing"]
    assert b["spacing_mm"]["median"] == pytest.approx(0.1)
    assert b["spacing_mm"]["max"] == pytest.approx(0.6)
    assert b["on_tissue_plane"] is True
    # 45 columns hold a B-scan; of the five without, the two within 0.1 mm (max_gap / 2) of
    # one show it, the middle three are a gap.
    assert (b["columns_measured"], b["columns_filled"], b["columns_gap"]) == (45, 2, 3)
    assert "45 measured, 2 filled from the nearest B-scan, 3 gap" in files["html"].read_text()


def test_a_report_without_bscans_says_so(tmp_path, scan, frame) -> None:
    files = write_report(tmp_path, bscans=[], **report_inputs(scan, frame))
    report = json.loads(files["json"].read_text())
    assert report["along_path"] is None
    assert "along_path_png" not in files and not (tmp_path / "along_path.png").exists()
    assert any("No B-scan" in n for n in report["notes"])
    assert "No B-scan was recorded in tracking mode" in files["html"].read_text()


# --------------------------------------------------------------------------------------------
# Bad input.


def test_bad_input_is_refused_with_the_problem_named(tmp_path, settings) -> None:
    with pytest.raises(ValueError, match="bscans: no B-scan"):
        along_path_image([])
    frame = np.zeros((48, 64, 3), dtype=np.uint8)
    pts = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    with pytest.raises(ValueError, match="covered: has shape"):
        coverage_image(frame, pts, np.array([True, False]))
    with pytest.raises(ValueError, match="covered: must be booleans"):
        coverage_image(frame, pts, np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="frame_bgr: must have dtype uint8"):
        coverage_image(frame.astype(float), pts, np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="different lengths: .*k=5"):
        error_statistics(KNOWN | {"k": [0, 0, 1, 1, 1]})
    with pytest.raises(ValueError, match=r"timeline\['image_err_px'\]: must hold numbers"):
        error_statistics(KNOWN | {"image_err_px": ["a"] * 6})
    with pytest.raises(ValueError, match=r"missing columns \['mode'\]"):
        error_statistics({k: v for k, v in KNOWN.items() if k != "mode"})
    b = line_bscans(settings, np.array([0.0]))[0]
    with pytest.raises(ValueError, match="polar: must have dtype uint8"):
        replace(b, polar=b.polar.astype(np.float32))
    with pytest.raises(ValueError, match=r"q: must have shape \(5,\)"):
        replace(b, q=np.zeros(3))
    with pytest.raises(ValueError, match="contact_state: must be 1, 2 or 3"):
        replace(b, contact_state=0)
    with pytest.raises(ValueError, match="covered: has shape"):
        write_report(tmp_path, title="x", frame_bgr=frame, drawn_px=pts, covered=np.ones(2, bool),
                     timeline=KNOWN, bscans=[b])  # fmt: skip
    assert not (tmp_path / "report.html").exists()  # validated before writing
