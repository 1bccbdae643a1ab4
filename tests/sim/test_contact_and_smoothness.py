"""Issue 16: contact kept with the paper's eta, and no bang-bang joints under a disturbed normal.

- Section IV-D wants the contact "maintained as long as possible" with eta_3 = -0.1 mm: with the
  contact hysteresis >= 95 % of the circle's tracking steps end in contact, in the kinematic
  model and through the twin's images; without it the probe chatters (Fig. 4 (d)).
- On a penetrable tissue the push of the approach (up to eta_2 = 0.2 mm) is not held: the
  penetration the B-scan shows is regulated to 0.05 mm, the depth mean stays below the paper's
  and the contact is kept.
- At psi = 84 deg insertion d travels at most three times its net motion and seldom sits at its
  step bound (the filter on m); taking each step's m as it comes, d is bang-bang.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from octscan.config import load_config
from octscan.control.contact_state import ContactState
from octscan.scan.metrics import JOINTS, scan_metrics
from octscan.scan.scenario import build_scenario
from octscan.scan.sensing import Measurement, bscan_penetration_mm
from octscan.sim.runner import run_scan

PAPER_ETA = ("control.eta.no_object_mm=2", "control.eta.near_mm=0.2", "control.eta.contact_mm=-0.1")


def _metrics(*overrides: str) -> dict[str, Any]:
    return scan_metrics(run_scan(build_scenario(load_config(None, list(overrides)))))


def test_the_default_eta_is_section_v_in_both_perception_modes():
    for mode in ("model", "images"):
        levels = build_scenario(load_config(None, [f"perception.mode={mode}"])).controller.eta
        assert (levels.no_object_mm, levels.near_mm, levels.contact_mm) == (2.0, 0.2, -0.1)


def test_the_penetration_is_regulated_in_model_mode_and_left_alone_in_images_mode():
    def setpoint(*overrides: str) -> float | None:
        return build_scenario(
            load_config(None, list(overrides))
        ).controller.contact_hysteresis.penetration_setpoint_mm

    assert setpoint("perception.mode=model") == 0.05
    assert setpoint("perception.mode=images") is None
    assert (
        setpoint("perception.mode=images", "control.contact_hysteresis.penetration_setpoint_mm=0.1")
        == 0.1
    )
    assert setpoint("control.contact_hysteresis.regulate_penetration=false") is None


@pytest.mark.parametrize(
    ("state", "gap_mm", "shown_mm"),
    [
        (ContactState.CONTACT, -0.12, 0.12),  # pressed in: the B-scan shows r - d_OCT = -gap
        (ContactState.CONTACT, -8e-15, 0.0),  # the rigid board's round-off reads 0
        (ContactState.NEAR, 0.05, 0.0),
        (ContactState.NO_OBJECT, math.inf, 0.0),
    ],
)
def test_model_mode_shows_the_penetration_a_bscan_would(state, gap_mm, shown_mm):
    sc = build_scenario(load_config(None, []))
    probe = sc.model.probe(sc.q_initial)
    meas = Measurement(probe.n, probe.s_ck_px, state, gap_mm, probe, 0.0)
    assert bscan_penetration_mm(meas) == pytest.approx(shown_mm)


def test_model_mode_keeps_the_contact_with_the_papers_eta():
    m = _metrics(*PAPER_ETA)
    assert m["done"]
    assert m["contact_ratio"] >= 0.95
    assert m["path_coverage"] >= 0.99


def test_without_the_hysteresis_the_papers_eta_3_chatters():
    m = _metrics(*PAPER_ETA, "control.contact_hysteresis.enabled=false")
    assert m["contact_ratio"] < 0.7


def test_images_mode_keeps_the_contact_with_the_papers_eta():
    # The paper's circle as Section V runs it, one step per desired point (229 steps through
    # the twin's images, not the ~2200 of the default 0.1 mm B-scan spacing).
    m = _metrics("perception.mode=images", *PAPER_ETA, "path.bscan_spacing_mm=1.0")
    assert m["done"]
    assert m["contact_ratio"] >= 0.95


@pytest.mark.parametrize("psi", [0, 84])
def test_on_penetrable_tissue_the_probe_stays_at_the_surface_and_in_contact(psi):
    # Table I's setup on a tissue the probe goes into: the approach's push (up to eta_2 =
    # 0.2 mm) is taken back to the 0.05 mm setpoint the B-scan's penetration is regulated to.
    table1 = (
        "sim.tissue=penetrable",
        f"sim.normal_noise_cone_deg={psi}",
        "path.bscan_spacing_mm=1.0",
    )
    m = _metrics(*PAPER_ETA, *table1)
    assert m["done"]
    assert m["contact_ratio"] >= 0.95
    assert m["depth_err_mm_mean"] < 0.09  # Table I's ψ = 0 depth mean in the paper
    held = _metrics(*PAPER_ETA, *table1, "control.contact_hysteresis.regulate_penetration=false")
    assert m["depth_err_mm_mean"] < 0.6 * held["depth_err_mm_mean"]


def test_sim_run_reports_the_smoothness_of_every_joint():
    m = _metrics()
    for name, unit in JOINTS:
        for key in (f"{name}_travel_{unit}", f"{name}_net_{unit}", f"{name}_travel_net_ratio"):
            assert key in m
        assert 0.0 <= m[f"{name}_at_step_bound_share"] <= 1.0
        assert m[f"{name}_travel_{unit}"] >= m[f"{name}_net_{unit}"]


@pytest.mark.parametrize("seed", [0, 6])
def test_at_psi_84_insertion_travels_at_most_three_times_its_net_motion(seed):
    # Table I's setup: one step per desired point (path.bscan_spacing_mm = path.spacing_mm).
    m = _metrics("sim.normal_noise_cone_deg=84", f"sim.seed={seed}", "path.bscan_spacing_mm=1.0")
    assert m["done"]
    assert m["d_travel_net_ratio"] <= 3.0
    assert m["d_at_step_bound_share"] < 0.1


def test_at_psi_84_taking_m_as_it_comes_makes_insertion_bang_bang():
    m = _metrics(
        "sim.normal_noise_cone_deg=84", "control.normal_filter_gain=1", "path.bscan_spacing_mm=1.0"
    )
    assert m["d_at_step_bound_share"] > 0.5
    assert m["d_travel_net_ratio"] > 20.0
