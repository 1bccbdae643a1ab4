"""The three contact states of Section IV-D and the quantized approach speed eta."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class ContactState(IntEnum):
    """State of the probe against the tissue, as the OCT image shows it (Section VI-B)."""

    NO_OBJECT = 1
    """I: nothing in the OCT image."""
    NEAR = 2
    """II: tissue seen, not touching the sheath."""
    CONTACT = 3
    """III: the tissue touches the sheath."""


@dataclass(frozen=True)
class EtaLevels:
    """eta_1 > eta_2 > 0 > eta_3 with -eta_3 < eta_2 [mm per step] (Section IV-D)."""

    no_object_mm: float = 2.0
    near_mm: float = 0.2
    contact_mm: float = -0.1

    def for_state(self, state: ContactState) -> float:
        """The eta of a contact state."""
        if state is ContactState.NO_OBJECT:
            return self.no_object_mm
        if state is ContactState.NEAR:
            return self.near_mm
        return self.contact_mm
