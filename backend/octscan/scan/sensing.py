"""Where a scan's observations come from, and the robot it runs on.

A :class:`Sensing` gives the controller its observations (:class:`Sensed`) and the metrics their
ground truth (:class:`StepTruth`). :class:`ModelSensing` is ``perception.mode: model`` (Section
V): the :class:`Plant`'s ground truth, with the configured noise, as measurements. The images
mode is :class:`~octscan.scan.image_sensing.ImageSensing`. Plants: the in-process
:class:`~octscan.scan.kinematic_sim.KinematicSim`, the twin over zenoh
(:class:`~octscan.sim.bridge_plant.BridgePlant`), a live robot
(:class:`~octscan.controller.live.LiveModelPlant`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from octscan.control.contact_state import ContactState
from octscan.kinematics.robot import ProbeKinematics
from octscan.scan.scenario import Scenario
from octscan.types import FloatArray
from octscan.world.contact_model import TOUCH_TOLERANCE_MM
from octscan.world.disturbance import perturb_in_cone


@dataclass
class Measurement:
    """What the sensors give at one instant (ground truth plus the configured noise)."""

    n: FloatArray
    s_px: FloatArray
    contact: ContactState
    gap_mm: float
    truth: ProbeKinematics
    """The probe as it really is (for the metrics; the controller never sees it)."""
    pushed_mm: float
    """Commanded penetration that the rigid tissue absorbed [mm]."""


def normal_estimate(scenario: Scenario, rng: np.random.Generator) -> FloatArray:
    """M as the controller gets it: the true m disturbed within the cone psi (Table I)."""
    cfg = scenario.config.sim
    return perturb_in_cone(
        scenario.plane.m,
        math.radians(cfg.normal_noise_cone_deg),
        rng,
        by_solid_angle=cfg.normal_noise_sampling == "uniform_solid_angle",
    )


class Plant(Protocol):
    """The robot a scan runs on: in process (:class:`KinematicSim`) or a twin over zenoh."""

    def measure(self) -> Measurement: ...
    def command(self, q_cmd: FloatArray) -> None: ...
    def true_q(self) -> FloatArray: ...
    def desired_in_image(self, t_d: FloatArray) -> FloatArray: ...
    def normal_estimate(self) -> FloatArray: ...
    def close(self) -> None: ...


class KinematicPlant(Plant, Protocol):
    """A plant that also says where its kinematics put the probe (the in-process one)."""

    def kinematic_probe(self) -> ProbeKinematics: ...


@dataclass(frozen=True)
class Sensed:
    """What the controller believes after a step's motion (for Algorithm 1's line 14)."""

    n: FloatArray
    s_px: FloatArray
    contact: ContactState
    penetration_mm: float | None = None
    """How far the sheath is pressed in, as the B-scan shows it [mm] (None: not measured)."""


@dataclass(frozen=True)
class StepTruth:
    """The ground truth after a step, for the metrics (the controller never sees it)."""

    t_c0_mm: FloatArray
    n: FloatArray
    s_px: FloatArray
    """The lens in the current true image [px]."""
    p_d_px: FloatArray
    """The desired point in the current true image [px]."""
    contact: ContactState
    gap_mm: float
    pushed_mm: float
    true_q: FloatArray
    perception: dict[str, float] = field(default_factory=dict)
    """Perception errors against this truth (images mode; NaN in model mode)."""


class Sensing(Protocol):
    """Where a scan's observations come from: the ground truth (model) or the images."""

    def initial(self) -> Sensed: ...
    def sense(self, q_cmd: FloatArray, dq: FloatArray) -> Sensed: ...
    def normal(self) -> FloatArray: ...
    def model(self, q_cmd: FloatArray) -> ProbeKinematics: ...
    def desired_px(self, k: int) -> FloatArray: ...
    def command(self, q_cmd: FloatArray) -> None: ...
    def truth(self, k: int) -> StepTruth: ...
    def close(self) -> None: ...


def bscan_penetration_mm(meas: Measurement) -> float:
    """The penetration a radial B-scan would show at this measurement [mm] (model mode).

    The B-scan sees the sheath's cross-section in the imaging plane, where the tissue line lies
    at d_OCT from the axis: the sheath is pressed in by r - d_OCT = -gap
    (:mod:`octscan.perception.oct_penetration` reads the same quantity from the contact arc in
    images mode). 0 out of contact, and on a rigid tissue, which the instrument rests on (its
    gap is 0 up to round-off: a penetration within the contact model's touch tolerance reads 0).
    """
    if meas.contact is not ContactState.CONTACT or not math.isfinite(meas.gap_mm):
        return 0.0
    pressed = -float(meas.gap_mm)
    return pressed if pressed > TOUCH_TOLERANCE_MM else 0.0


class ModelSensing:
    """perception.mode model: the plant's ground truth as measurements (Section V).

    The measurements carry the configured noise; the Jacobians come from the model at the
    commanded configuration.
    """

    def __init__(self, scenario: Scenario, plant: Plant) -> None:
        self.scenario = scenario
        self.plant = plant
        self.meas = plant.measure()

    def sense(self, q_cmd: FloatArray, dq: FloatArray) -> Sensed:
        self.meas = self.plant.measure()
        return self.initial()

    def initial(self) -> Sensed:
        meas = self.meas
        return Sensed(meas.n, meas.s_px, meas.contact, bscan_penetration_mm(meas))

    def normal(self) -> FloatArray:
        return self.plant.normal_estimate()

    def model(self, q_cmd: FloatArray) -> ProbeKinematics:
        return self.scenario.model.probe(q_cmd)

    def surface_point_mm(self, q_cmd: FloatArray) -> FloatArray:
        """The push bound's point of the tissue surface (controller.Observation): the plane's."""
        return self.scenario.plane.point_mm

    @property
    def moves_in_real_time(self) -> bool:
        """Whether the plant is a robot moving in real time (controller.Observation.passing_check).

        A plant stepped from command to command (``sim run``'s) is seen at each command only.
        """
        return bool(getattr(self.plant, "moves_in_real_time", False))

    def command_px(self, q_cmd: FloatArray) -> FloatArray | None:
        """Where the commanded configuration puts the probe in the image, on the model [px].

        controller.Observation.s_command_px: a live robot's joint states lag the command.
        """
        return self.scenario.model.probe(q_cmd).s_ck_px

    def desired_px(self, k: int) -> FloatArray:
        return self.plant.desired_in_image(self.scenario.path_axis_mm[k])

    def command(self, q_cmd: FloatArray) -> None:
        self.plant.command(q_cmd)

    def truth(self, k: int) -> StepTruth:
        meas = self.meas
        true = meas.truth
        return StepTruth(
            t_c0_mm=true.t_c0_oct,
            n=true.n,
            s_px=true.s_ck_px,
            p_d_px=self.desired_px(k),
            contact=meas.contact,
            gap_mm=meas.gap_mm,
            pushed_mm=meas.pushed_mm,
            true_q=self.plant.true_q(),
        )

    def close(self) -> None:
        self.plant.close()


class PlantPoseSensing(ModelSensing):
    """Model sensing whose push bound holds the plant's lens, not the model's (path check).

    The images mode's controller sees its probe registered on the markers, where the robot's
    kinematics put it, and bounds that lens' push (control/limits/push.py). A dry run on a plant
    with the images mode's model errors (scan/path_check.py) keeps the model's Jacobians at the
    commanded q, whose lens is millimetres off the plant's (the camera's J_c error carries the
    channel with it); bounding the model's lens would hold the plant's off the tissue. So the
    surface is moved along m by the plant's lens height over the model's: the bound then holds
    the plant's lens, as the images-mode controller holds its estimate.
    """

    def __init__(
        self, scenario: Scenario, plant: KinematicPlant, command_point: bool = False
    ) -> None:
        super().__init__(scenario, plant)
        self.kinematic_plant = plant
        self.command_point = command_point

    def command_px(self, q_cmd: FloatArray) -> FloatArray | None:
        """The model's point at the command when ``command_point``, else None.

        ``command_point``: a dry run of a model-mode scan, whose controller holds that point
        too. None: the images mode's controller, which this stands in for, has no such point.
        """
        return super().command_px(q_cmd) if self.command_point else None

    def surface_point_mm(self, q_cmd: FloatArray) -> FloatArray:
        plane = self.scenario.plane
        model_lens = self.scenario.model.probe(q_cmd).t_c0_oct
        true_lens = self.kinematic_plant.kinematic_probe().t_c0_oct
        return plane.point_mm - plane.m * float(plane.m @ (true_lens - model_lens))
