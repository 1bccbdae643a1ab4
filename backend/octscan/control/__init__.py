"""The controller of Section IV: one QP per step (eqs 6-20) and Algorithm 1."""
