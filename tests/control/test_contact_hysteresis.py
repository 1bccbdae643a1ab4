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
