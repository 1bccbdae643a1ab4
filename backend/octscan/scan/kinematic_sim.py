"""The kinematic simulation's robot, in process: the true robot and tissue of Section V.

:class:`KinematicSim` is the :class:`~octscan.scan.sensing.Plant` that ``sim run`` uses by
default and that the service's path check dry-runs a path on (it lives here, below both, so that
the service does not import the simulator).
"""

from __future__ import annotations

import numpy as np

from octscan.kinematics.robot import ProbeKinematics
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Measurement, normal_estimate
from octscan.types import FloatArray
from octscan.world.contact_model import contact_state, oct_gap_mm, rest_on_surface
from octscan.world.model_errors import model_errors
from octscan.world.true_robot import TrueRobot, rotated_scaled_jc


class KinematicSim:
    """The true robot, the tissue and the sensors of Section V's simulation."""

    def __init__(self, scenario: Scenario) -> None:
        cfg = model_errors(scenario.config)
        self.scenario = scenario
        self.rng = np.random.default_rng(scenario.config.sim.seed)
        true_jc = rotated_scaled_jc(
            scenario.mapping.J_c, cfg.jc_scale_error, cfg.jc_rotation_error_deg
        )
        self.robot = TrueRobot(
            scenario.model,
            scenario.mapping,
            true_jc,
            scenario.q_initial,
            cfg.backlash_bending_tendon_mm,
            cfg.backlash_endoscope_tendon_mm,
        )

    def true_probe(self) -> tuple[ProbeKinematics, float]:
        """The probe as it really is, and the commanded penetration [mm] (rigid tissue only)."""
        sc = self.scenario
        probe = self.robot.probe()
        if sc.config.sim.tissue == "rigid":
            return rest_on_surface(probe, sc.plane, sc.config.robot.sheath_radius_mm, sc.camera)
        return probe, 0.0

    def kinematic_probe(self) -> ProbeKinematics:
        """The probe where the true robot's kinematics put it (a rigid tissue not applied)."""
        return self.robot.probe()

    def measure(self) -> Measurement:
        sc = self.scenario
        probe, pushed_mm = self.true_probe()
        noise = sc.config.sim.image_noise_px
        s = probe.s_ck_px + (self.rng.normal(0.0, noise, 2) if noise > 0 else 0.0)
        gap = oct_gap_mm(probe.t_c0_oct, probe.n, sc.plane, sc.config.robot.sheath_radius_mm)
        return Measurement(
            n=probe.n,
            s_px=s,
            contact=contact_state(gap, sc.config.oct.perception_depth_mm),
            gap_mm=gap,
            truth=probe,
            pushed_mm=pushed_mm,
        )

    def command(self, q_cmd: FloatArray) -> None:
        """The robot carries out the commanded configuration (one control step)."""
        self.robot.command(q_cmd)

    def true_q(self) -> FloatArray:
        """The configuration as it really is (5,)."""
        return self.robot.q

    def close(self) -> None:
        """Nothing to release in process."""

    def camera_position(self) -> FloatArray:
        """True t_c0_ck [mm] (3,)."""
        q = self.robot.q
        return np.array([q[3], q[4], 0.0])

    def desired_in_image(self, t_d: FloatArray) -> FloatArray:
        """Where the desired point appears in the current (true) camera image [px]."""
        return self.scenario.camera.project(t_d - self.camera_position())

    def normal_estimate(self) -> FloatArray:
        return normal_estimate(self.scenario, self.rng)
