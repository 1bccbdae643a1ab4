"""The synthetic OCT B-scan of the digital twin (Sections II, VI-B; Fig. 5 (d))."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d

from octscan.control.contact_state import ContactState
from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.instrument import InstrumentGeometry
from octscan.kinematics.robot import RobotModel, channel_rotation
from octscan.twin.oct_bscan import (
    BScanSettings,
    TissueLayer,
    benchmark_bscan,
    polar_to_cartesian,
    synthesize_bscan,
    write_samples,
)
from octscan.world.contact_model import oct_gap_mm
from octscan.world.scene import TissuePlane

S = BScanSettings()
THRESHOLD = 120.0
"""Grey level a detector calls tissue (the noise floor sits around 30, the tissue above 150)."""


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def pose(gap_mm: float, tilt_rad: float = 0.0, spin_rad: float = 0.0, r_out: float = 0.5):
    """Lens at the origin, n tilted by tilt about x, body frame spun by spin about n.

    The tissue is the plane whose normal is -y of F_c0, placed so that the imaging plane's
    distance from the axis to the tissue line is r_out + gap.
    """
    R = rot_x(tilt_rad) @ rot_z(spin_rad)
    m = np.array([0.0, -1.0, 0.0])
    t = np.zeros(3)
    sin_nm = math.sqrt(1.0 - float(R[:, 2] @ m) ** 2)
    h = (r_out + gap_mm) * sin_nm
    return t, R, TissuePlane(m=m, point_mm=t - h * m)


def scan(gap_mm: float, settings: BScanSettings = S, seed: int = 0, **kw):
    t, R, plane = pose(gap_mm, r_out=settings.sheath_outer_radius_mm, **kw)
    return synthesize_bscan(t, R, plane, settings, np.random.default_rng(seed))


def detect_surface(polar: np.ndarray, settings: BScanSettings) -> np.ndarray:
    """The paper's detector in its simplest form: discard the first h_s + h_m rows, smooth along
    the A-line, take the first row above THRESHOLD (NaN if none)."""
    start = int(math.ceil(settings.h_s_px + settings.h_m_px))
    img = polar[start:].astype(float)
    smooth = uniform_filter1d(img, 3, axis=0, mode="nearest")
    above = smooth > THRESHOLD
    found = above.any(axis=0)
    return np.where(found, start + np.argmax(above, axis=0), np.nan)


# ------------------------------------------------------------------------------------------------
# Geometry and truth.


def test_d_oct_and_gap_agree_with_the_contact_model_for_random_robot_poses():
    model = RobotModel(
        camera=PinholeCamera(320.0, 320.0, 319.5, 239.5, 640, 480),
        instrument=InstrumentGeometry(),
        t_ck_ch=np.array([-7.0, 5.0, 0.0]),
        R_ck_ch=channel_rotation(np.array([0.17365, 0.0, 0.98481])),
    )
    rng = np.random.default_rng(1)
    sigma = model.instrument.lens_sigma_mm
    small = BScanSettings(a_lines=64, depth_samples=64)
    checked = 0
    for _ in range(60):
        q_ins = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(0, 80)])
        t, _ = model.point_ck(q_ins, sigma)
        t = t + np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), 0.0])
        R = model.frame_ck(q_ins, sigma)
        m = rng.normal(size=3)
        m /= np.linalg.norm(m)
        plane = TissuePlane(m=m, point_mm=t - rng.uniform(-1.0, 4.0) * m)
        b = synthesize_bscan(t, R, plane, small, np.random.default_rng(0))
        expected = oct_gap_mm(t, R[:, 2], plane, small.sheath_outer_radius_mm)
        assert b.gap_mm == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert b.d_oct_mm == pytest.approx(expected + small.sheath_outer_radius_mm, abs=1e-12)
        assert b.penetration_mm == pytest.approx(max(0.0, -expected), abs=1e-12)
        checked += 1
    assert checked == 60


def test_contact_state_in_the_three_regimes_and_parallel():
    assert scan(-0.2).contact_state is ContactState.CONTACT
    assert scan(0.0).contact_state is ContactState.CONTACT
    assert scan(0.3, tilt_rad=0.4).contact_state is ContactState.NEAR
    assert scan(3.4).contact_state is ContactState.NEAR
    assert scan(3.6).contact_state is ContactState.NO_OBJECT
    # n along m: the imaging plane is parallel to the tissue, no line, nothing seen.
    t = np.zeros(3)
    plane = TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0.0, 0.0, 1.0]))
    b = synthesize_bscan(t, np.eye(3), plane, S, np.random.default_rng(0))
    assert b.d_oct_mm == math.inf and b.contact_state is ContactState.NO_OBJECT
    assert np.all(np.isnan(b.surface_row))
    assert b.penetration_mm == 0.0


def test_penetration_is_reported_and_the_probe_is_not_moved():
    b = scan(-0.12)
    assert b.penetration_mm == pytest.approx(0.12)
    assert b.gap_mm == pytest.approx(-0.12)
    assert b.d_oct_mm == pytest.approx(0.38)


# ------------------------------------------------------------------------------------------------
# The sheath and marker bands (h_s, h_m of Section VI-B).


def row_profile(b, cols=slice(None)) -> np.ndarray:
    return np.median(b.polar[:, cols].astype(float), axis=1)


def test_settings_derive_h_s_and_h_m_in_rows():
    px = S.depth_pixel_mm
    assert px == pytest.approx((0.15 + 0.08 + 3.5) / 255)
    assert S.h_s_px == pytest.approx(0.15 / px)
    assert S.h_m_px == pytest.approx(0.08 / px)
    none = BScanSettings(marker_arc_rad=0.0)
    assert none.h_m_px == 0.0
    assert none.depth_pixel_mm == pytest.approx((0.15 + 3.5) / 255)


@pytest.mark.parametrize("marker", [True, False])
def test_band_rows_are_where_the_settings_put_them(marker):
    settings = BScanSettings() if marker else BScanSettings(marker_thickness_mm=0.0)
    prof = row_profile(scan(10.0, settings))  # nothing in range
    h_s, h_m = settings.h_s_px, settings.h_m_px
    band_end = h_s + h_m
    bright = np.flatnonzero(prof > 200)
    # The bands are one bright block from row 0 to the last row before h_s + h_m...
    assert bright[0] == 0
    assert np.array_equal(bright, np.arange(bright[-1] + 1))
    assert band_end - 1.5 <= bright[-1] <= band_end
    # ...and nothing of them beyond.
    assert prof[int(math.ceil(band_end)) :].max() < 60
    # The sheath's outer wall is its brightest row (row 0 is the inner wall), at h_s.
    sheath_rows = prof[1 : int(math.floor(h_s)) + 1]
    assert abs(1 + int(np.argmax(sheath_rows)) - h_s) <= 1.0
    if marker:
        # The marker's outer surface is the brightest row of the marker band, at h_s + h_m.
        first = int(math.ceil(h_s)) + 1
        marker_rows = prof[first : int(math.floor(band_end)) + 1]
        assert abs(first + int(np.argmax(marker_rows)) - band_end) <= 1.0


def test_a_partial_marker_shows_only_over_its_arc():
    settings = BScanSettings(marker_arc_rad=math.pi / 2, marker_center_rad=math.pi)
    b = scan(10.0, settings)
    n = settings.a_lines
    covered = slice(n // 2 - n // 16, n // 2 + n // 16)  # around pi
    bare = slice(0, n // 8)
    band_rows = slice(int(math.ceil(settings.h_s_px)) + 1, int(math.floor(settings.h_s_px + 3)))
    assert row_profile(b, covered)[band_rows].min() > 200
    assert row_profile(b, bare)[band_rows].max() < 60


# ------------------------------------------------------------------------------------------------
# The tissue.


@pytest.mark.parametrize(
    ("gap", "tilt", "spin"),
    [(0.4, 0.0, 0.0), (1.2, 0.3, 1.0), (2.5, -0.5, 2.5), (3.2, 0.1, -1.3), (0.05, 0.0, 0.4)],
)
def test_detected_surface_matches_the_truth_for_near_poses(gap, tilt, spin):
    b = scan(gap, tilt_rad=tilt, spin_rad=spin)
    assert b.contact_state is ContactState.NEAR
    truth = b.surface_row
    seen = np.isfinite(truth)
    assert seen.sum() >= 20
    found = detect_surface(b.polar, S)
    # Where the truth has tissue the detector finds it within 2 rows; elsewhere it finds nothing.
    np.testing.assert_array_less(np.abs(found[seen] - truth[seen]), 2.0 + 1e-9)
    far = np.flatnonzero(~seen)
    assert np.all(np.isnan(found[far]))
    # The closest point is where the geometry says: gap / px rows beyond the bands.
    expected = S.h_s_px + S.h_m_px + gap / S.depth_pixel_mm
    assert np.nanmin(truth) == pytest.approx(expected, abs=0.05)


def contact_cols(b, settings: BScanSettings = S, tol: float = 1e-6) -> np.ndarray:
    return np.flatnonzero(np.abs(b.surface_row - (settings.h_s_px + settings.h_m_px)) < tol)


def test_in_contact_the_surface_starts_at_the_bands_over_an_arc_that_widens():
    start = S.h_s_px + S.h_m_px
    widths = []
    detected_widths = []
    for p in (0.02, 0.08, 0.2, 0.35):
        b = scan(-p, spin_rad=0.7)
        assert b.contact_state is ContactState.CONTACT
        assert b.penetration_mm == pytest.approx(p)
        arc = contact_cols(b)
        assert arc.size >= 1
        # The truth's arc is the profile's, centred on the tissue direction.
        assert arc.size == pytest.approx(b.contact_arc_rad / (2 * math.pi) * S.a_lines, abs=2)
        found = detect_surface(b.polar, S)
        assert np.all(found[arc] <= math.ceil(start) + 1)
        # Everywhere the surface is on or below the sheath: the tissue wraps it, never enters.
        assert np.nanmin(b.surface_row) >= start - 1e-9
        widths.append(arc.size)
        detected_widths.append(int(np.sum(found <= math.ceil(start) + 1)))
    assert widths == sorted(widths) and widths[-1] > 3 * widths[0]
    assert detected_widths == sorted(detected_widths) and detected_widths[-1] > detected_widths[0]


def test_the_compliant_surface_blends_back_to_the_plane():
    b = scan(-0.2)
    phi = b.a_line_angle_rad - b.tissue_direction_rad
    d = b.d_oct_mm
    seen = np.isfinite(b.surface_row) & (np.cos(phi) > 0.02)
    rho = (b.surface_row[seen] - S.h_s_px - S.h_m_px) * S.depth_pixel_mm + 0.5
    # The surface in the imaging plane: x across the tissue line, z from the axis towards it.
    x, z = rho * np.sin(phi[seen]), rho * np.cos(phi[seen])
    order = np.argsort(x)
    x, z = x[order], z[order]
    w = z - d  # how far the surface is pushed below the undeformed plane
    assert np.all(w >= -1e-9)
    # It wraps the sheath (z = sqrt(r^2 - x^2)) in the middle and never enters it.
    inside = np.abs(x) < 0.05
    np.testing.assert_allclose(z[inside], np.sqrt(0.25 - x[inside] ** 2), atol=1e-6)
    assert np.all(x**2 + z**2 >= 0.25 - 1e-9)
    # Continuous slope (a Hertz edge, no kink) between neighbouring A-lines...
    slope = np.diff(z) / np.diff(x)
    assert np.max(np.abs(np.diff(slope))) < 0.25
    # ...and less and less pushed away from the contact: the tissue returns to the plane.
    near = w[(np.abs(x) > 0.3) & (np.abs(x) < 0.5)].mean()
    far = w[(np.abs(x) > 1.5) & (np.abs(x) < 2.5)].mean()
    assert near > 2 * far > 0


def test_nothing_beyond_the_bands_when_nothing_is_in_range():
    empty = scan(100.0, seed=3).polar
    for b in (scan(3.8, seed=3), scan(12.0, tilt_rad=0.9, seed=3)):
        assert b.contact_state is ContactState.NO_OBJECT
        assert np.all(np.isnan(b.surface_row))
        # Same seed: the very same image as with no tissue at all (only bands and noise)...
        np.testing.assert_array_equal(b.polar, empty)
        # ...in which a detector finds nothing.
        assert np.all(np.isnan(detect_surface(b.polar, S)))
    t = np.zeros(3)
    parallel = TissuePlane(m=np.array([0.0, 0.0, -1.0]), point_mm=np.array([0.0, 0.0, 0.2]))
    b = synthesize_bscan(t, np.eye(3), parallel, S, np.random.default_rng(3))
    np.testing.assert_array_equal(b.polar, empty)


def layer_means(b, settings: BScanSettings, cols: np.ndarray) -> list[float]:
    """Mean grey level of each layer's interior below the surface, in A-lines cols."""
    px = settings.depth_pixel_mm
    tops = np.concatenate([[0.0], np.cumsum([lay.thickness_mm for lay in settings.layers[:-1]])])
    bottoms = np.append(tops[1:], tops[-1] + 0.4)
    means = []
    for top, bottom in zip(tops, bottoms, strict=True):
        values = []
        for k in cols:
            cos_phi = math.cos(b.a_line_angle_rad[k] - b.tissue_direction_rad)
            r_top = b.surface_row[k] + top / cos_phi / px
            r_bot = b.surface_row[k] + bottom / cos_phi / px
            lo, hi = int(math.ceil(r_top + 1.5)), int(math.floor(r_bot - 1.5))
            values.extend(b.polar[lo : hi + 1, k].astype(float))
        means.append(float(np.mean(values)))
    return means


def test_layers_darken_with_depth_under_the_surface():
    monotone = (
        TissueLayer("a", 0.15, -8.0, 1.0),
        TissueLayer("b", 0.15, -13.0, 1.0),
        TissueLayer("c", 0.15, -18.0, 1.0),
        TissueLayer("d", math.inf, -23.0, 1.0),
    )
    settings = BScanSettings(layers=monotone)
    b = scan(0.3, settings, seed=5)
    cols = np.flatnonzero(np.cos(b.a_line_angle_rad - b.tissue_direction_rad) > 0.95)
    means = layer_means(b, settings, cols)
    assert all(a > b_ + 8 for a, b_ in zip(means, means[1:], strict=False)), means


def test_default_mucosa_has_a_dark_muscularis_mucosae_and_fades_with_depth():
    b = scan(0.3, seed=6)
    cols = np.flatnonzero(np.cos(b.a_line_angle_rad - b.tissue_direction_rad) > 0.95)
    epi, lp, mm, sm, mp = layer_means(b, S, cols)
    assert epi > lp > mm and sm > mm + 10 and sm > mp
    # Overall the signal falls with depth (Beer-Lambert): the top is the brightest.
    assert epi > sm > mp


def to_db(grey: np.ndarray, settings: BScanSettings = S) -> np.ndarray:
    span = settings.display_ceiling_db - settings.display_floor_db
    return settings.display_floor_db + grey.astype(float) * span / 255.0


def test_beer_lambert_attenuation_along_the_a_line():
    mu = 2.0
    settings = BScanSettings(layers=(TissueLayer("uniform", math.inf, -8.0, mu),), noise_sigma=0.0)
    b = scan(0.3, settings, seed=7)
    cols = np.flatnonzero(np.cos(b.a_line_angle_rad - b.tissue_direction_rad) > 0.99)
    px = settings.depth_pixel_mm
    depths = np.arange(int(0.1 / px), int(0.9 / px))
    profile = np.mean(
        [to_db(b.polar[int(round(b.surface_row[k])) + depths, k]) for k in cols], axis=0
    )
    slope_db_per_mm = np.polyfit(depths * px, profile, 1)[0]
    # Round trip: -2 mu 10 log10(e) dB per mm of depth.
    assert slope_db_per_mm == pytest.approx(-2 * mu * 10 * math.log10(math.e), rel=0.15)


def test_layers_are_pushed_down_and_compressed_under_the_probe():
    p = 0.45
    b = scan(-p, seed=4)
    arc = contact_cols(b)
    assert arc.size > 100
    offsets = np.arange(0, 40)
    start = int(math.ceil(S.h_s_px + S.h_m_px))
    mean = np.mean([b.polar[start + offsets, k].astype(float) for k in arc], axis=0)
    mean = uniform_filter1d(mean, 3)
    dip = offsets[8 + int(np.argmin(mean[8:32]))] + start - (S.h_s_px + S.h_m_px)
    # The dark muscularis mucosae: its centre 0.30 mm under the surface, squeezed by 1 - eps.
    eps = p / (p + S.compression_depth_mm)
    compressed = 0.30 * (1 - eps) / S.depth_pixel_mm
    uncompressed = 0.30 / S.depth_pixel_mm
    assert abs(dip - compressed) <= 2.0 < abs(dip - uncompressed)


def test_weak_surface_and_weak_tissue_are_darker():
    strong = scan(0.5, seed=2)
    weak = scan(0.5, BScanSettings(surface_reflectivity=0.01, tissue_gain_db=-12.0), seed=2)
    k = int(np.nanargmin(strong.surface_row))
    r = int(round(strong.surface_row[k]))
    assert weak.polar[r - 1 : r + 20, k - 2 : k + 3].mean() < (
        strong.polar[r - 1 : r + 20, k - 2 : k + 3].mean() - 30
    )


# ------------------------------------------------------------------------------------------------
# Randomness and artefacts.


def test_same_seed_same_image_other_seed_other_speckle():
    a = scan(0.8, seed=11)
    b = scan(0.8, seed=11)
    c = scan(0.8, seed=12)
    np.testing.assert_array_equal(a.polar, b.polar)
    np.testing.assert_array_equal(a.surface_row, c.surface_row)  # the truth does not depend on it
    differ = np.mean(a.polar != c.polar)
    assert differ > 0.5
    # The speckle decorrelates between seeds: compare the texture (each row's mean removed) of
    # a patch of tissue facing the probe.
    k = int(np.nanargmin(a.surface_row))
    r = int(a.surface_row[k]) + 3
    pa = a.polar[r : r + 20, k - 10 : k + 10].astype(float)
    pc = c.polar[r : r + 20, k - 10 : k + 10].astype(float)
    pa -= pa.mean(axis=1, keepdims=True)
    pc -= pc.mean(axis=1, keepdims=True)
    assert abs(np.corrcoef(pa.ravel(), pc.ravel())[0, 1]) < 0.2
    pb = b.polar[r : r + 20, k - 10 : k + 10].astype(float)
    pb -= pb.mean(axis=1, keepdims=True)
    assert np.corrcoef(pa.ravel(), pb.ravel())[0, 1] == pytest.approx(1.0)


def test_speckle_is_correlated_over_about_a_pixel_and_fully_developed():
    b = scan(100.0, BScanSettings(noise_sigma=0.0), seed=4)
    noise = b.polar[40:, :].astype(float)
    lag = [np.corrcoef(noise[:, :-k].ravel(), noise[:, k:].ravel())[0, 1] for k in (1, 4)]
    assert lag[0] > 0.3 and abs(lag[1]) < 0.1
    # speckle_contrast 0: the tissue looks smooth (lower spread below the surface).
    smooth = scan(0.3, BScanSettings(speckle_contrast=0.0, noise_sigma=0.0), seed=4)
    full = scan(0.3, BScanSettings(noise_sigma=0.0), seed=4)
    k = int(np.nanargmin(full.surface_row))
    r = int(round(full.surface_row[k])) + 3
    assert smooth.polar[r : r + 5, k - 10 : k + 10].std() < (
        0.5 * full.polar[r : r + 5, k - 10 : k + 10].std()
    )


def test_artefacts_ghost_streaks_and_nurd():
    ghost = BScanSettings(ghost_depth_mm=1.5)
    b = scan(100.0, ghost)
    row = 1.5 / ghost.depth_pixel_mm
    prof = row_profile(b)
    assert prof[int(round(row))] > THRESHOLD > prof[int(round(row)) + 5]

    streaky = BScanSettings(streak_count=3)
    b = scan(100.0, streaky, seed=9)
    bright_cols = np.flatnonzero(np.median(b.polar[40:], axis=0) > 100)
    assert 1 <= bright_cols.size <= 3

    nurd = BScanSettings(nurd_amplitude_rad=0.1)
    b = scan(1.0, nurd, seed=8)
    nominal = 2 * math.pi * np.arange(nurd.a_lines) / nurd.a_lines
    jitter = b.a_line_angle_rad - nominal
    assert 0.02 < np.max(np.abs(jitter)) <= 0.1 + 1e-12
    assert np.all(np.diff(b.a_line_angle_rad) > 0)
    straight = scan(1.0, seed=8)
    assert np.nanmax(np.abs(b.surface_row - straight.surface_row)) > 1.0
    seen = np.isfinite(b.surface_row)
    found = detect_surface(b.polar, nurd)
    np.testing.assert_array_less(np.abs(found[seen] - b.surface_row[seen]), 2.0 + 1e-9)


# ------------------------------------------------------------------------------------------------
# Validation.


def test_bad_poses_raise_value_error():
    t, R, plane = pose(1.0)
    rng = np.random.default_rng(0)
    bad_n = R.copy()
    bad_n[:, 2] *= 1.01
    with pytest.raises(ValueError, match="unit"):
        synthesize_bscan(t, bad_n, plane, S, rng)
    nan_R = R.copy()
    nan_R[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        synthesize_bscan(t, nan_R, plane, S, rng)
    with pytest.raises(ValueError, match="finite"):
        synthesize_bscan(np.array([0.0, np.inf, 0.0]), R, plane, S, rng)
    with pytest.raises(ValueError, match="shape"):
        synthesize_bscan(np.zeros(2), R, plane, S, rng)
    with pytest.raises(ValueError, match="shape"):
        synthesize_bscan(t, R[:2], plane, S, rng)
    skew = R.copy()
    skew[:, 0] = R[:, 2]  # unit columns, not a rotation
    with pytest.raises(ValueError, match="rotation"):
        synthesize_bscan(t, skew, plane, S, rng)
    with pytest.raises(ValueError, match="unit"):
        synthesize_bscan(t, R, TissuePlane(m=2 * plane.m, point_mm=plane.point_mm), S, rng)
    with pytest.raises(ValueError, match="finite"):
        synthesize_bscan(
            t, R, TissuePlane(m=np.array([np.nan, 0.0, 0.0]), point_mm=plane.point_mm), S, rng
        )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"a_lines": 7}, "a_lines"),
        ({"a_lines": 64.0}, "a_lines"),
        ({"depth_samples": 8}, "depth_samples"),
        ({"sheath_inner_radius_mm": 0.6}, "sheath_outer_radius_mm"),
        ({"sheath_outer_radius_mm": math.nan}, "finite"),
        ({"marker_thickness_mm": -0.1}, "marker_thickness_mm"),
        ({"marker_arc_rad": 7.0}, "marker_arc_rad"),
        ({"range_mm": 0.0}, "range_mm"),
        ({"speckle_contrast": 1.5}, "speckle_contrast"),
        ({"noise_sigma": -1.0}, "noise_sigma"),
        ({"display_floor_db": 0.0}, "display_ceiling_db"),
        ({"nurd_amplitude_rad": 0.5}, "nurd_amplitude_rad"),
        ({"ghost_depth_mm": 10.0}, "ghost_depth_mm"),
        ({"streak_count": -1}, "streak_count"),
        ({"layers": ()}, "layers"),
        ({"layers": (TissueLayer("x", 0.1, -10.0, 1.0),)}, "inf"),
        ({"layers": (TissueLayer("x", math.inf, -10.0, -1.0),)}, "attenuation"),
    ],
)
def test_bad_settings_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BScanSettings(**kwargs)


# ------------------------------------------------------------------------------------------------
# Display, samples, benchmark.


def test_cartesian_view_has_the_probe_at_the_centre():
    b = scan(1.0)
    cart = polar_to_cartesian(b.polar, S, 401)
    assert cart.shape == (401, 401) and cart.dtype == np.uint8
    outer = S.sheath_inner_radius_mm + S.display_depth_mm
    mm_per_px = 2 * outer / 401
    c = 200
    assert cart[c, c] == 0  # inside the sheath: no signal
    ring = int(round((S.sheath_inner_radius_mm + 0.05) / mm_per_px))
    assert cart[c, c + ring] > 200 and cart[c - ring, c] > 200  # the sheath
    # The tissue is towards phi_0 (here +y of the frame: down on screen) at ~gap beyond the bands.
    assert b.tissue_direction_rad == pytest.approx(math.pi / 2)
    down = cart[c:, c].astype(float)
    surface_px = (S.sheath_inner_radius_mm + (S.h_s_px + S.h_m_px) * S.depth_pixel_mm + 1.0) / (
        mm_per_px
    )
    window = down[int(surface_px) - 4 : int(surface_px) + 5]
    assert window.max() > 200
    with pytest.raises(ValueError, match="polar"):
        polar_to_cartesian(b.polar[:, :10], S, 100)


def test_write_samples_and_benchmark(tmp_path: Path):
    paths = write_samples(tmp_path)
    assert [p.name for p in paths] == [
        "twin_bscan_no_object.png",
        "twin_bscan_near.png",
        "twin_bscan_contact.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in paths)
    result = benchmark_bscan(3)
    assert result["n"] == 9 and 0 < result["median_ms"] <= result["p99_ms"]
