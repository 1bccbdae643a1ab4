"""The QP's constraints, one per file: visibility (eq. 20) and the actuators (eq. 8)."""
