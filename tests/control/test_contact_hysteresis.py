"""The contact hysteresis (Section IV-D: contact "maintained as long as possible").

The paper's three eta levels stay; in state III the hysteresis decides when eta_3 retracts: once
the controller's own estimate of its push exceeds release_mm, after dwell_steps of contact, and
again after a retraction that did not lose the contact. Otherwise the contact step holds (0).
"""

from __future__ import annotations

import pytest

from octscan.control.contact_hysteresis import (
    ContactMemory,
    HysteresisSettings,
    contact_eta,
    remember,
)
from octscan.control.contact_state import ContactState, EtaLevels

PAPER = EtaLevels(no_object_mm=2.0, near_mm=0.2, contact_mm=-0.1)
I, II, III = ContactState.NO_OBJECT, ContactState.NEAR, ContactState.CONTACT


def _run(states, settings, pushes=None):
    """The etas of a sequence of start states (pushes: each step's motion into the tissue)."""
    memory = ContactMemory()
    etas = []
    for i, state in enumerate(states):
        eta, retracted = contact_eta(PAPER, settings, memory, state)
        etas.append(eta)
        push = (pushes[i] if pushes else 0.0) if eta >= 0 else eta  # a retraction moves out
        memory = remember(memory, state, retracted, push)
    return etas


def test_disabled_is_section_iv_d_as_written():
    off = HysteresisSettings(enabled=False)
    assert _run([I, II, III, III, II], off) == [2.0, 0.2, -0.1, -0.1, 0.2]


def test_states_i_and_ii_keep_the_paper_levels():
    on = HysteresisSettings(dwell_steps=0)
    assert _run([I, I, II, II], on) == [2.0, 2.0, 0.2, 0.2]


def test_a_fresh_contact_is_held_not_retracted():
    # The approach that made the contact is not undone: eta = 0 while nothing says it pushes.
    on = HysteresisSettings(dwell_steps=0)
    assert _run([II, III, III, III, III], on) == [0.2, 0.0, 0.0, 0.0, 0.0]


def test_it_retracts_once_its_push_estimate_exceeds_release_then_holds_again():
    on = HysteresisSettings(release_mm=0.1, dwell_steps=0, relief=False)
    # Pressed in by 0.06 mm per step (the estimate): the third contact step has 0.12 > 0.1.
    etas = _run([III, III, III, III, III], on, pushes=[0.06] * 5)
    assert etas == [0.0, 0.0, -0.1, 0.0, 0.0]


def test_after_dwell_steps_of_contact_it_retracts():
    on = HysteresisSettings(dwell_steps=3, relief=False)
    assert _run([III] * 8, on) == [0.0, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0, -0.1]


def test_a_retraction_that_keeps_the_contact_is_followed_by_another_until_it_is_lost():
    on = HysteresisSettings(dwell_steps=2, relief=True)
    # Contact is still detected after the first retraction: pressed in, relieve on.
    etas = _run([III, III, III, III, III, II, III], on)
    assert etas == [0.0, 0.0, -0.1, -0.1, -0.1, 0.2, 0.0]


def test_losing_the_contact_resets_the_memory():
    memory = remember(ContactMemory(), III, False, 0.3)
    assert memory.in_contact and memory.push_mm == pytest.approx(0.3)
    assert remember(memory, II, False, 0.0) == ContactMemory()


# The push of the approach, measured: a penetration the B-scan shows is regulated to the setpoint.
REGULATED = HysteresisSettings(dwell_steps=3, relief=True, penetration_setpoint_mm=0.05)


def test_a_measured_penetration_above_the_setpoint_is_retracted_by_its_excess():
    # The approach ended 0.12 mm into the tissue: one step takes the 0.07 mm excess back.
    eta, retract = contact_eta(PAPER, REGULATED, ContactMemory(), III, penetration_mm=0.12)
    assert eta == pytest.approx(-0.07)
    assert not retract


def test_the_regulated_retraction_is_never_more_than_eta_3():
    eta, _ = contact_eta(PAPER, REGULATED, ContactMemory(), III, penetration_mm=0.4)
    assert eta == pytest.approx(PAPER.contact_mm)


def test_below_the_setpoint_it_pushes_gently_back_towards_it():
    eta, _ = contact_eta(PAPER, REGULATED, ContactMemory(), III, penetration_mm=0.01)
    assert eta == pytest.approx(0.04)
    # Never more than the setpoint itself, however shallow the measured touch.
    eta, _ = contact_eta(PAPER, REGULATED, ContactMemory(), III, penetration_mm=1e-5)
    assert 0.0 < eta <= 0.05


def test_with_a_penetration_measured_the_dwell_and_relief_do_not_break_the_contact():
    memory = ContactMemory(in_contact=True, push_mm=0.0, since_retract=10, retracted=True)
    eta, retract = contact_eta(PAPER, REGULATED, memory, III, penetration_mm=0.05)
    assert eta == pytest.approx(0.0) and not retract


def test_a_measured_zero_a_rigid_board_keeps_the_rules():
    # Nothing measured (a rigid board the instrument rests on): hold, dwell and relief as before.
    memory = ContactMemory()
    etas = []
    for _ in range(5):
        eta, retracted = contact_eta(PAPER, REGULATED, memory, III, penetration_mm=0.0)
        etas.append(eta)
        memory = remember(memory, III, retracted, min(eta, 0.0))
    assert etas == [0.0, 0.0, 0.0, -0.1, -0.1]


def test_its_own_push_past_release_retracts_by_eta_3_whatever_the_measurement():
    memory = ContactMemory(in_contact=True, push_mm=0.15, since_retract=1)
    eta, retract = contact_eta(PAPER, REGULATED, memory, III, penetration_mm=0.02)
    assert eta == pytest.approx(-0.1) and retract


def test_without_a_setpoint_the_measurement_is_ignored():
    off = HysteresisSettings(dwell_steps=0, penetration_setpoint_mm=None)
    eta, _ = contact_eta(PAPER, off, ContactMemory(), III, penetration_mm=0.15)
    assert eta == 0.0
