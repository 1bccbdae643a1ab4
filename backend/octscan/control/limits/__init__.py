"""The QP's constraints, one per file: the visibility constraint (eq. 20) and the actuators (eq. 8)."""
