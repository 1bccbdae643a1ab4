"""One closed-loop scan on the simulation: ``octscan sim run`` (Algorithm 1, Section V).

:func:`run_scan` picks the robot and the observations that the config names — the in-process
kinematic simulation (:class:`~octscan.scan.kinematic_sim.KinematicSim`), the twin over zenoh
(``sim.transport: bridge``), or the twin's images (``perception.mode: images``, in process or
over zenoh) — and loops :class:`~octscan.scan.stepper.ScanStepper` until the path is done or
``control.max_steps``. The loop itself, its sensing protocols and its result live in
:mod:`octscan.scan`, below the service that runs the same loop on a live robot.
"""

from __future__ import annotations

import time

from octscan.scan.image_sensing import ImageSensing, SensorPlant
from octscan.scan.kinematic_sim import KinematicSim
from octscan.scan.result import ScanResult
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import ModelSensing, Plant, Sensing
from octscan.scan.stepper import ScanStepper


def make_plant(scenario: Scenario) -> Plant:
    """The plant that ``sim.transport`` names."""
    if scenario.config.sim.transport == "bridge":
        from octscan.sim.bridge_plant import BridgePlant

        return BridgePlant(scenario)
    return KinematicSim(scenario)


def make_sensor_plant(scenario: Scenario) -> SensorPlant:
    """The twin with its images that ``sim.transport`` names: in process or over zenoh."""
    if scenario.config.sim.transport == "bridge":
        from octscan.sim.bridge_plant import BridgeSensorPlant

        return BridgeSensorPlant(scenario)
    from octscan.sim.twin_plant import TwinPlant

    return TwinPlant(scenario.config)


def make_sensing(scenario: Scenario, plant: Plant | None = None) -> Sensing:
    """The sensing that ``perception.mode`` (and ``sim.transport``) name."""
    if scenario.config.perception.mode == "images":
        if plant is not None:
            raise ValueError("perception.mode images runs on the twin's images, not on a Plant")
        return ImageSensing(scenario, make_sensor_plant(scenario))
    return ModelSensing(scenario, make_plant(scenario) if plant is None else plant)


def run_scan(
    scenario: Scenario,
    keep_problems: bool = False,
    plant: Plant | None = None,
    sensing: Sensing | None = None,
) -> ScanResult:
    """Run Algorithm 1 until the path is done or max_steps.

    On ``plant`` (default: the plant of ``sim.transport``; in ``perception.mode: images``, the
    twin's images), or with the observations of ``sensing`` (which the caller then closes).
    """
    start = time.perf_counter()
    own = sensing is None and plant is None
    used = make_sensing(scenario, plant) if sensing is None else sensing
    try:
        stepper = ScanStepper(scenario, used, keep_problems)
        while stepper.step() is not None:
            pass
        stepper.result.wall_time_s = time.perf_counter() - start
        return stepper.result
    finally:
        if own:
            used.close()
