"""``octscan sim``: scans on the simulation (Section V) and the twin, and Table I.

:func:`~octscan.sim.runner.run_scan` picks the plant (in process, the twin in process, the twin
over zenoh) and loops the stepper of :mod:`octscan.scan`; the physics it runs on is
:mod:`octscan.world`. ``sim.scenario`` and ``sim.metrics`` are deprecated re-exports of their new
homes in :mod:`octscan.scan`, kept for one release.
"""
