"""The digital twin: synthetic sensors (camera, OCT B-scan) of the simulated robot and tissue.

Its physics (tissue plane, contact, true robot, model errors, B-scan layout) is
:mod:`octscan.world`, shared with the kinematic simulation and the 3D view; the objects it builds
from a config (camera, model, mapping, path) are :class:`octscan.scan.scenario.Scenario`. It never
imports :mod:`octscan.sim`, which sits above it (``sim`` runs scans on the twin).
"""
