"""Contact detection from OCT B-scans (Section VI-B), checked on the digital twin's B-scans."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from octscan.config import load_config
from octscan.control.contact_state import ContactState
from octscan.perception.oct_contact import (
    ContactDetection,
    ContactDetectorSettings,
    calibrate_band_rows,
    detect_contact,
)
from octscan.twin.oct_bscan import BScan, BScanSettings, synthesize_bscan
from octscan.twin.simulator import bscan_settings
from octscan.world.scene import TissuePlane

S = bscan_settings(load_config(None, []))
"""The twin's layout as the simulator uses it (3 mm range beyond a 0.5 mm sheath)."""
SET_SEED = 2021
SET_SIZE = 900
SET_VARIANTS = 12
STATES = (ContactState.NO_OBJECT, ContactState.NEAR, ContactState.CONTACT)


def detector_for(settings: BScanSettings, **overrides) -> ContactDetectorSettings:
    """Detector settings from the B-scan layout, as a consumer of the BScan message builds them."""
    return ContactDetectorSettings.from_layout(
        start_radius_mm=settings.sheath_inner_radius_mm,
        depth_pixel_mm=settings.depth_pixel_mm,
        sheath_outer_radius_mm=settings.sheath_outer_radius_mm,
        marker_thickness_mm=settings.marker_mm,
        **overrides,
    )


def rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def random_pose(rng: np.random.Generator, gap_mm: float, tilt_rad: float, r_out: float = 0.5):
    """A random probe frame, and the plane at gap_mm from its sheath with n . m = sin(tilt).

    tilt is the angle between the probe direction n and the tissue surface (0: n parallel to the
    tissue, the paper's goal m . n = 0). The body frame's spin about n is random, so the tissue
    appears at any A-line, across the seam of the polar image too.
    """
    R = (
        rot(2, rng.uniform(-math.pi, math.pi))
        @ rot(1, rng.uniform(-1, 1))
        @ rot(0, rng.uniform(-1, 1))
    )
    R = R @ rot(2, rng.uniform(-math.pi, math.pi))
    n = R[:, 2]
    v = rng.standard_normal(3)
    u = v - (v @ n) * n
    u /= np.linalg.norm(u)
    m = math.cos(tilt_rad) * u + math.sin(tilt_rad) * n
    t = rng.uniform(-5.0, 5.0, 3)
    h = (r_out + gap_mm) * math.cos(tilt_rad)  # d_OCT = h / sqrt(1 - (n.m)^2)
    return t, R, TissuePlane(m=m, point_mm=t - h * m)


def scan_at(
    gap_mm: float, settings: BScanSettings = S, seed: int = 0, tilt_rad: float = 0.05
) -> BScan:
    rng = np.random.default_rng(seed)
    t, R, plane = random_pose(rng, gap_mm, tilt_rad, settings.sheath_outer_radius_mm)
    return synthesize_bscan(t, R, plane, settings, rng)


# ------------------------------------------------------------------------------------------------
# The labelled set: distance, tilt, noise and artefacts mixed.


@dataclass(frozen=True)
class Sample:
    scan: BScan
    settings: BScanSettings
    gap_mm: float
    tilt_rad: float


def set_variants(rng: np.random.Generator) -> list[BScanSettings]:
    """Noise and artefact mixes: every knob random; ghost in 1/2, streaks in 2/3, NURD in 1/2."""
    out = []
    for i in range(SET_VARIANTS):
        out.append(
            replace(
                S,
                speckle_contrast=float(rng.uniform(0.6, 1.0)),
                noise_sigma=float(rng.uniform(0.0, 8.0)),
                tissue_gain_db=float(rng.uniform(-12.0, 0.0)),
                surface_reflectivity=float(rng.uniform(0.15, 0.35)),
                ghost_depth_mm=(
                    float(rng.uniform(0.2, S.display_depth_mm - 0.05)) if i % 2 == 0 else None
                ),
                streak_count=int(rng.integers(1, 4)) if i % 3 != 2 else 0,
                nurd_amplitude_rad=float(rng.uniform(0.05, 0.3)) if i % 4 < 2 else 0.0,
            )
        )
    return out


@pytest.fixture(scope="module")
def labelled_set() -> list[Sample]:
    """SET_SIZE twin B-scans, seed SET_SEED: gap uniform in [-0.5, 4.5] mm (pressed in by up to
    the sheath's radius, to 1.5 mm beyond the 3 mm range, boundaries included), tilt |n.m| < 0.1
    for 70 % and up to 30 deg for the rest, each twelfth of the set with its own noise mix."""
    rng = np.random.default_rng(SET_SEED)
    variants = set_variants(rng)
    samples = []
    for i in range(SET_SIZE):
        settings = variants[i * SET_VARIANTS // SET_SIZE]  # grouped: the twin caches its tables
        gap = float(rng.uniform(-0.5, 4.5))
        small = rng.random() < 0.7
        tilt = float(rng.uniform(-0.1, 0.1) if small else rng.uniform(-0.52, 0.52))
        t, R, plane = random_pose(rng, gap, tilt, settings.sheath_outer_radius_mm)
        samples.append(Sample(synthesize_bscan(t, R, plane, settings, rng), settings, gap, tilt))
    return samples


def confusion_text(conf: np.ndarray) -> str:
    head = "truth \\ detected " + " ".join(f"{s.name:>9}" for s in STATES)
    rows = [f"{s.name:>16} " + " ".join(f"{v:9d}" for v in conf[k]) for k, s in enumerate(STATES)]
    return "\n".join([head, *rows])


def test_the_contact_state_is_right_on_99_percent_of_a_mixed_labelled_set(labelled_set):
    conf = np.zeros((3, 3), dtype=int)
    wrong, wrong_gaps_mm = [], []
    for smp in labelled_set:
        found = detect_contact(smp.scan.polar, detector_for(smp.settings))
        conf[smp.scan.contact_state - 1, found.state - 1] += 1
        if found.state is not smp.scan.contact_state:
            wrong_gaps_mm.append(smp.gap_mm)
            wrong.append(
                f"gap {smp.gap_mm:+.4f} mm tilt {math.degrees(smp.tilt_rad):+.0f} deg: "
                f"{smp.scan.contact_state.name} seen as {found.state.name} (h_i {found.h_i_px:.2f})"
            )
    n = conf.sum()
    accuracy = np.trace(conf) / n
    recall = conf.diagonal() / conf.sum(axis=1)
    report = (
        f"\n{confusion_text(conf)}\naccuracy {accuracy:.4f} on {n} B-scans (seed {SET_SEED}); "
        "recall "
        + ", ".join(f"{s.name} {r:.3f}" for s, r in zip(STATES, recall, strict=True))
        + "\n"
        + "\n".join(wrong)
    )
    print(report)
    assert n == SET_SIZE
    assert conf.sum(axis=1).min() >= 80, "every state well represented" + report
    assert accuracy >= 0.99, report
    assert recall.min() >= 0.97, report
    # The errors are the ambiguous neighbourhoods of the state boundaries (a row is 0.0127 mm).
    for gap in wrong_gaps_mm:
        assert abs(gap) < 0.03 or abs(gap - S.range_mm) < 0.03, report


def test_no_tissue_in_the_image_is_never_seen_as_tissue(labelled_set):
    """Noise, speckle, ghosts, streaks and the bands never make a false NEAR (or CONTACT)."""
    empty = [s for s in labelled_set if not np.isfinite(s.scan.surface_row).any()]
    assert len(empty) >= 200
    states = [detect_contact(s.scan.polar, detector_for(s.settings)).state for s in empty]
    assert all(state is ContactState.NO_OBJECT for state in states)


def test_detected_gap_follows_the_true_gap_when_near(labelled_set):
    errors, first_white = [], []
    for smp in labelled_set:
        if 0.05 < smp.gap_mm < S.range_mm - 0.05:
            found = detect_contact(smp.scan.polar, detector_for(smp.settings))
            assert found.state is ContactState.NEAR
            errors.append(found.gap_mm - smp.gap_mm)
            first_white.append(np.nanmin(found.surface_row_px) - np.nanmin(smp.scan.surface_row))
    err_px = np.abs(np.array(errors)) / S.depth_pixel_mm
    assert len(errors) >= 300
    # h_i from the surface reflection's peak: within 2 rows always, ~half a row typically; the
    # first white row alone sits ~1.5 rows above the surface (the log display widens the PSF).
    assert err_px.max() < 2.0
    assert np.median(err_px) < 1.0
    assert np.median(np.abs(first_white)) > np.median(err_px) + 0.5


# ------------------------------------------------------------------------------------------------
# Focused claims.


@pytest.mark.parametrize("noise_sigma", [0.0, 2.0, 12.0])
def test_the_sheath_and_marker_band_alone_is_no_object(noise_sigma):
    settings = replace(S, noise_sigma=noise_sigma)
    for seed in range(5):
        found = detect_contact(scan_at(10.0, settings, seed).polar, detector_for(settings))
        assert found.state is ContactState.NO_OBJECT
        assert math.isnan(found.h_i_px) and math.isnan(found.gap_mm)
        assert np.all(np.isnan(found.surface_row_px))
        assert not found.mask.any()


def test_without_a_marker_the_sheath_alone_is_no_object_and_contact_is_at_h_s():
    settings = replace(S, marker_thickness_mm=0.0)
    det = detector_for(settings)
    assert det.band_rows_px == pytest.approx(settings.h_s_px)
    assert detect_contact(scan_at(10.0, settings).polar, det).state is ContactState.NO_OBJECT
    assert detect_contact(scan_at(-0.1, settings).polar, det).state is ContactState.CONTACT
    assert detect_contact(scan_at(0.2, settings).polar, det).state is ContactState.NEAR


@pytest.mark.parametrize("streaks", [1, 2, 6])
def test_a_streak_alone_is_no_object(streaks):
    settings = replace(S, streak_count=streaks, noise_sigma=4.0)
    for seed in range(5):
        found = detect_contact(scan_at(10.0, settings, seed).polar, detector_for(settings))
        assert found.state is ContactState.NO_OBJECT


def test_a_painted_full_height_bright_a_line_is_no_object_and_does_not_hide_tissue():
    det = detector_for(S)
    empty = scan_at(10.0).polar.copy()
    empty[:, 100] = 255
    empty[:, 300:302] = 230  # two adjacent A-lines: its pixels have 5 white neighbours
    assert detect_contact(empty, det).state is ContactState.NO_OBJECT
    near = scan_at(1.0)
    painted = near.polar.copy()
    painted[:, int(np.nanargmin(near.surface_row))] = 255  # right through the nearest point
    assert detect_contact(painted, det).state is ContactState.NEAR


@pytest.mark.parametrize("ghost_mm", [0.2, 0.245, 0.3, 1.0, 3.2])
def test_a_ghost_line_is_not_tissue(ghost_mm):
    """A ghost line across all A-lines at a fixed depth, also at the band's edge (0.23 mm)."""
    settings = replace(S, ghost_depth_mm=ghost_mm, noise_sigma=4.0, streak_count=1)
    det = detector_for(settings)
    for seed in range(4):
        assert detect_contact(scan_at(10.0, settings, seed).polar, det).state is (
            ContactState.NO_OBJECT
        )
        assert detect_contact(scan_at(-0.2, settings, seed).polar, det).state is (
            ContactState.CONTACT
        )
        assert detect_contact(scan_at(0.6, settings, seed).polar, det).state is ContactState.NEAR


def test_pure_noise_frames_are_no_object():
    det = detector_for(S)
    heavy = replace(S, noise_sigma=12.0, speckle_contrast=1.0, nurd_amplitude_rad=0.3)
    for seed in range(40):
        assert detect_contact(scan_at(10.0, heavy, seed).polar, det).state is (
            ContactState.NO_OBJECT
        )
    rng = np.random.default_rng(3)
    for _ in range(20):
        # Gaussian grey noise around the twin's noise floor, bands and all: 6 sigma below white.
        noise = np.clip(rng.normal(30.0, 15.0, (S.depth_samples, S.a_lines)), 0, 255)
        assert detect_contact(noise.astype(np.uint8), det).state is ContactState.NO_OBJECT


def test_the_imaging_plane_parallel_to_the_tissue_is_no_object():
    plane = TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0.0, 0.0, 0.6]))
    b = synthesize_bscan(np.zeros(3), np.eye(3), plane, S, np.random.default_rng(0))
    assert detect_contact(b.polar, detector_for(S)).state is ContactState.NO_OBJECT


def test_h_i_decreases_as_the_probe_approaches_and_reaches_the_band_in_contact():
    det = detector_for(S)
    gaps = np.arange(2.8, 0.0, -0.2)
    h = []
    for k, gap in enumerate(gaps):
        found = detect_contact(scan_at(float(gap), seed=k).polar, det)
        assert found.state is ContactState.NEAR
        assert found.h_i_px == pytest.approx(det.band_rows_px + gap / S.depth_pixel_mm, abs=1.5)
        assert found.gap_mm == pytest.approx(gap, abs=2 * S.depth_pixel_mm)
        h.append(found.h_i_px)
    assert np.all(np.diff(h) < 0)
    for k, gap in enumerate((0.0, -0.05, -0.2, -0.45)):
        found = detect_contact(scan_at(gap, seed=100 + k).polar, det)
        assert found.state is ContactState.CONTACT
        assert found.h_i_px == det.first_kept_row and found.gap_mm == 0.0


def test_h_i_is_the_surface_the_twin_drew():
    det = detector_for(S)
    for k, gap in enumerate((0.08, 0.5, 1.7, 2.9)):
        b = scan_at(gap, seed=k)
        found = detect_contact(b.polar, det)
        assert found.h_i_px == pytest.approx(np.nanmin(b.surface_row), abs=1.5)
        seen = np.isfinite(found.surface_row_px)
        # The first white row is at most ~2 rows above the surface (the reflection's spread).
        diff = b.surface_row[seen] - found.surface_row_px[seen]
        assert np.all(np.isfinite(b.surface_row[seen]))
        assert diff.min() > -1.0 and diff.max() < 3.0


def test_tissue_across_the_image_seam_is_one_group():
    det = detector_for(S)
    for k, gap in enumerate((2.97, 1.0, -0.1)):
        b = scan_at(gap, seed=k)
        ref = detect_contact(b.polar, det)
        cut = int(np.nanargmin(b.surface_row))  # put the nearest A-line on the seam
        rolled = detect_contact(np.ascontiguousarray(np.roll(b.polar, -cut, axis=1)), det)
        assert ref.state is rolled.state is b.contact_state
        assert rolled.h_i_px == pytest.approx(ref.h_i_px, abs=1e-9)
        np.testing.assert_array_equal(np.roll(ref.mask, -cut, axis=1), rolled.mask)


def test_the_mask_is_the_processed_image_and_matches_the_surface_rows():
    det = detector_for(S)
    found: ContactDetection = detect_contact(scan_at(0.7).polar, det)
    assert found.mask.dtype == np.uint8 and found.mask.shape == (S.depth_samples, S.a_lines)
    assert set(np.unique(found.mask)) <= {0, 255}
    assert not found.mask[: det.first_kept_row].any()
    white = found.mask > 0
    has = white.any(axis=0)
    np.testing.assert_array_equal(np.isfinite(found.surface_row_px), has)
    np.testing.assert_array_equal(found.surface_row_px[has], np.argmax(white, axis=0)[has])


# ------------------------------------------------------------------------------------------------
# Calibration of h_s + h_m (Section VI-B: "we first calibrate the values of h_s and h_m").


@pytest.mark.parametrize(
    "layout",
    [
        {},
        {"marker_thickness_mm": 0.0},
        {"sheath_inner_radius_mm": 0.3, "marker_thickness_mm": 0.12, "depth_samples": 320},
    ],
)
def test_calibrate_band_rows_recovers_the_layout_band_within_a_row(layout):
    settings = replace(S, streak_count=2, noise_sigma=4.0, nurd_amplitude_rad=0.2, **layout)
    frames = [scan_at(10.0, settings, seed).polar for seed in range(5)]
    band = calibrate_band_rows(frames)
    nominal = settings.h_s_px + settings.h_m_px
    assert abs(band - nominal) < 1.0
    # It never discards fewer rows than the band occupies, so the detector behaves the same.
    calibrated = ContactDetectorSettings(band_rows_px=band, depth_pixel_mm=settings.depth_pixel_mm)
    assert calibrated.first_kept_row == detector_for(settings).first_kept_row
    for k, gap in enumerate((10.0, 1.0, -0.2)):
        b = scan_at(gap, settings, seed=k)
        assert detect_contact(b.polar, calibrated).state is b.contact_state


def test_calibration_takes_a_ghost_at_the_band_edge_into_the_band():
    settings = replace(S, ghost_depth_mm=0.25)
    band = calibrate_band_rows([scan_at(10.0, settings, seed).polar for seed in range(3)])
    assert band >= math.ceil(S.h_s_px + S.h_m_px) + 1


# ------------------------------------------------------------------------------------------------
# Invalid inputs.


@pytest.mark.parametrize(
    ("polar", "match"),
    [
        (np.zeros((256, 512), dtype=np.float64), "dtype uint8"),
        (np.zeros((256, 512), dtype=np.uint16), "dtype uint8"),
        (np.zeros(512, dtype=np.uint8), "2-D"),
        (np.zeros((2, 256, 512), dtype=np.uint8), "2-D"),
        (np.zeros((0, 512), dtype=np.uint8), "empty"),
        (np.zeros((256, 0), dtype=np.uint8), "empty"),
        (np.zeros((19, 512), dtype=np.uint8), "none below the band"),
        ([[0, 1], [2, 3]], "numpy array"),
    ],
)
def test_bad_images_raise_value_error(polar, match):
    with pytest.raises(ValueError, match=match):
        detect_contact(polar, detector_for(S))


def test_bad_settings_object_raises_value_error():
    with pytest.raises(ValueError, match="settings"):
        detect_contact(np.zeros((256, 512), dtype=np.uint8), None)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"band_rows_px": -1.0}, "band_rows_px"),
        ({"band_rows_px": math.nan}, "band_rows_px"),
        ({"depth_pixel_mm": 0.0}, "depth_pixel_mm"),
        ({"depth_pixel_mm": math.inf}, "depth_pixel_mm"),
        ({"threshold": 0}, "threshold"),
        ({"threshold": 256}, "threshold"),
        ({"threshold": 120.5}, "threshold"),
        ({"threshold": True}, "threshold"),
        ({"background_margin": -1}, "background_margin"),
        ({"min_neighbours": 9}, "min_neighbours"),
        ({"min_group_px": 0}, "min_group_px"),
        ({"streak_fraction": 0.0}, "streak_fraction"),
        ({"streak_fraction": 1.5}, "streak_fraction"),
        ({"surface_rise_grey": -1.0}, "surface_rise_grey"),
        ({"contact_tolerance_px": -0.5}, "contact_tolerance_px"),
    ],
)
def test_bad_settings_raise_value_error(kwargs, match):
    base = {"band_rows_px": 18.2, "depth_pixel_mm": 0.0127}
    with pytest.raises(ValueError, match=match):
        ContactDetectorSettings(**{**base, **kwargs})


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.35, 0.0127, 0.3, 0.08), "sheath_outer_radius_mm"),
        ((0.35, 0.0, 0.5, 0.08), "depth_pixel_mm"),
        ((0.35, 0.0127, 0.5, -0.01), "marker_thickness_mm"),
        ((-0.1, 0.0127, 0.5, 0.08), "start_radius_mm"),
        ((math.nan, 0.0127, 0.5, 0.08), "start_radius_mm"),
    ],
)
def test_bad_layouts_raise_value_error(args, match):
    with pytest.raises(ValueError, match=match):
        ContactDetectorSettings.from_layout(*args)
    with pytest.raises(ValueError, match="band_rows_px"):
        ContactDetectorSettings.from_layout(0.35, 0.0127, 0.5, 0.08, band_rows_px=3.0)


def test_bad_calibration_frames_raise_value_error():
    good = scan_at(10.0).polar
    with pytest.raises(ValueError, match="at least one"):
        calibrate_band_rows([])
    with pytest.raises(ValueError, match=r"empty_polars\[1\].*differs"):
        calibrate_band_rows([good, good[:, :256]])
    with pytest.raises(ValueError, match=r"empty_polars\[0\].*uint8"):
        calibrate_band_rows([good.astype(float)])
    with pytest.raises(ValueError, match="no sheath band"):
        calibrate_band_rows([np.zeros_like(good)])
    with pytest.raises(ValueError, match="no 3 dark rows"):
        calibrate_band_rows([np.full_like(good, 200)])
    with pytest.raises(ValueError, match="threshold"):
        calibrate_band_rows([good], threshold=0)


def test_the_configs_detector_keys_default_to_the_detectors_own_defaults():
    import dataclasses

    from octscan.config import OctContactConfig

    defaults = {f.name: f.default for f in dataclasses.fields(ContactDetectorSettings)}
    for name, value in OctContactConfig().model_dump().items():
        if name != "marker_thickness_mm":
            assert defaults[name] == value, name
