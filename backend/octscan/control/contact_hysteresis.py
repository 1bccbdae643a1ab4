"""Contact hysteresis (issue 16): keep the contact "as long as possible" (Section IV-D).

Section IV-D quantizes eta by the contact state and retracts (eta_3 < 0) whenever contact is
detected, so as not to push on the tissue, while asking that contact "be maintained as long as
possible". Applied at every contact step, the retraction undoes the approach that made the
contact: the probe leaves the surface, approaches again at eta_2, and chatters (Fig. 4 (d);
half of the tracking steps out of contact in octscan's kinematic simulation).

The hysteresis keeps the paper's three levels and decides, in state III, *when* eta_3 applies:

- the controller keeps an estimate of how far it has pushed since the contact began, the sum of
  its own predicted motions into the tissue along m, -m^T J_r Delta q, over the contact steps
  (0 at the step that first detects contact: the surface was met somewhere within the approach);
- it retracts by eta_3 once that estimate exceeds ``release_mm`` (a retraction of |eta_3| then
  leaves the probe on the surface), and after ``dwell_steps`` steps of uninterrupted contact
  (the push the estimate does not see: model errors, a disturbed m);
- a retraction after which contact is still detected shows that the probe was pressed in by
  more than |eta_3|: the next step retracts again, and so on until the contact is lost (the
  relief that the paper's eta_3 gives at every contact step);
- otherwise, in contact, eta = 0: the depth task holds the probe where it touches.

States I and II keep eta_1 and eta_2 and reset the memory. The same three levels and the same
tradeoff as the paper's (retractions against pushing too hard), with the retraction spent where
it does not cost the contact.

The push of the approach. The step that first detects contact crossed the surface somewhere
within its eta_2 = 0.2 mm, and the rules above hold that push: on a rigid board the instrument
deflects and it costs nothing, into a penetrable tissue it is depth error (up to 0.2 mm, 0.1 on
average). What the controller cannot predict, the OCT B-scan measures: a sheath pressed into
the tissue sees it wrap over an arc that widens with the penetration
(:mod:`octscan.perception.oct_penetration`). With ``penetration_setpoint_mm`` set and a
penetration measured (> 0), a contact step regulates it:

- eta = p_s - p for a measured penetration p, bounded to [eta_3, p_s]: above the setpoint a
  retraction by the excess, never more than the paper's |eta_3| (an excess larger than that
  takes several steps, each leaving the sheath on the surface); below it a push of at most p_s,
  which keeps a probe that the tracking motion lifts from leaving the surface;
- the dwell and relief rules, there for the push nothing measures, give way to the measurement
  (the estimate's release_mm still bounds a push the controller itself makes).

A measured 0 (a rigid board, or just touching) leaves the rules above as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

from octscan.control.contact_state import ContactState, EtaLevels


@dataclass(frozen=True)
class HysteresisSettings:
    """When a contact step retracts; ``enabled`` False is Section IV-D as written."""

    enabled: bool = True
    release_mm: float = 0.1
    """Retract once the estimated push since the contact began exceeds this [mm]."""
    dwell_steps: int = 10
    """Retract after this many contact steps without a retraction (0: never by time)."""
    relief: bool = True
    """A retraction after which contact is still detected is followed by another."""
    penetration_setpoint_mm: float | None = None
    """Regulate a measured penetration to this [mm] (module doc); None: the rules alone."""


@dataclass(frozen=True)
class ContactMemory:
    """What the hysteresis remembers between steps."""

    in_contact: bool = False
    """The last step started in state III."""
    push_mm: float = 0.0
    """Estimated push into the tissue since the contact began [mm]."""
    since_retract: int = 0
    """Contact steps since the contact began or since the last retraction."""
    retracted: bool = False
    """The last step was a retraction."""


def contact_eta(
    levels: EtaLevels,
    settings: HysteresisSettings,
    memory: ContactMemory,
    state: ContactState,
    penetration_mm: float | None = None,
) -> tuple[float, bool]:
    """The eta of a step that starts in ``state``, and whether it is a retraction.

    ``penetration_mm`` is the penetration the step's B-scan shows (None: not measured). A
    regulating step (module doc) counts as no retraction for the relief and dwell rules.
    """
    if not settings.enabled or state is not ContactState.CONTACT:
        return levels.for_state(state), state is ContactState.CONTACT
    push = memory.push_mm if memory.in_contact else 0.0
    setpoint = settings.penetration_setpoint_mm
    if (
        setpoint is not None
        and penetration_mm is not None
        and penetration_mm > 0.0
        and not push > settings.release_mm
    ):
        return regulated_eta(levels, setpoint, penetration_mm), False
    since = memory.since_retract if memory.in_contact else 0
    relief = settings.relief and memory.in_contact and memory.retracted
    retract = (
        relief
        or push > settings.release_mm
        or (settings.dwell_steps > 0 and since >= settings.dwell_steps)
    )
    return (levels.contact_mm if retract else 0.0), retract


def remember(
    memory: ContactMemory, state: ContactState, retracted: bool, push_mm: float
) -> ContactMemory:
    """The memory after a step that started in ``state`` and moved ``push_mm`` into the tissue.

    ``push_mm`` is the step's predicted motion against m, -m^T J_r Delta q [mm].
    """
    if state is not ContactState.CONTACT:
        return ContactMemory()
    push = memory.push_mm if memory.in_contact else 0.0
    since = memory.since_retract if memory.in_contact else 0
    return ContactMemory(
        in_contact=True,
        push_mm=push + float(push_mm),
        since_retract=0 if retracted else since + 1,
        retracted=retracted,
    )


def regulated_eta(levels: EtaLevels, setpoint_mm: float, penetration_mm: float) -> float:
    """The eta that brings a measured penetration back to the setpoint [mm].

    eta = p_s - p, bounded below by eta_3 (a retraction of at most the paper's |eta_3|) and
    above by p_s (a push of at most the setpoint: from a penetration p > 0 it cannot press the
    sheath deeper than 2 p_s).
    """
    error = float(setpoint_mm) - float(penetration_mm)
    return min(max(error, levels.contact_mm), float(setpoint_mm))
