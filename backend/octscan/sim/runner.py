"""One closed-loop scan on the kinematic simulation (Algorithm 1 on the true robot of Section V).

Per step: measure (ground truth, plus the configured errors), build and solve the QP, accumulate
Delta q into the commanded q, move the true robot, then measure again to evaluate the errors
against the desired point the step aimed at — the controller's own estimates for Algorithm 1's
thresholds, the ground truth for the reported metrics.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from octscan.control.algorithm1 import Mode, ScanProgress
from octscan.control.contact_state import ContactState
from octscan.control.controller import Controller, ControlStep, Observation
from octscan.control.verified_solver import SolveCounts, VerifiedQpSolver
from octscan.errors import SolverError
from octscan.kinematics.robot import ProbeKinematics
from octscan.sim.contact_model import contact_state, oct_gap_mm, rest_on_surface
from octscan.sim.disturbance import perturb_in_cone
from octscan.sim.model_errors import model_errors
from octscan.sim.scenario import Scenario
from octscan.sim.true_robot import TrueRobot, rotated_scaled_jc
from octscan.types import FloatArray

TIMELINE_COLUMNS = (
    "step", "mode", "k", "contact_state", "eta_mm",
    "alpha_rad", "beta_rad", "d_mm", "qx_mm", "qy_mm",
    "dalpha_rad", "dbeta_rad", "dd_mm", "dqx_mm", "dqy_mm",
    "true_qx_mm", "true_qy_mm",
    "t_x_mm", "t_y_mm", "t_z_mm", "td_x_mm", "td_y_mm", "td_z_mm",
    "n_x", "n_y", "n_z",
    "s_u_px", "s_v_px", "pd_u_px", "pd_v_px",
    "orientation_err", "image_err_px", "depth_err_mm", "err3d_mm", "gap_mm", "pushed_mm",
    "thresholds_held", "solver", "osqp_iterations", "step_ms", "solve_ms", "contact_detected",
    "marker0_err_px", "marker1_err_px", "probe_position_err_mm", "probe_direction_err_deg",
    "normal_err_deg", "path_err_px", "markers_seen", "marker0_frames_lost", "marker1_frames_lost",
    "perception_ms", "board_ms",
)  # fmt: skip
"""Columns of the per-step timeline (each step measured after its motion)."""

PERCEPTION_COLUMNS = (
    "marker0_err_px", "marker1_err_px", "probe_position_err_mm", "probe_direction_err_deg",
    "normal_err_deg", "path_err_px", "markers_seen", "marker0_frames_lost", "marker1_frames_lost",
    "perception_ms", "board_ms",
)  # fmt: skip
"""Perception against the ground truth (NaN in perception.mode model): each marker's filtered
position, the registered lens position (in F_ck) and direction, the board's normal, the desired
point carried by the board; markers detected this step and the frames each has been lost for;
wall times of the control path's
perception and of the board."""

Q_COLUMNS = ("alpha_rad", "beta_rad", "d_mm", "qx_mm", "qy_mm")
"""The commanded configuration q after the step."""
DQ_COLUMNS = ("dalpha_rad", "dbeta_rad", "dd_mm", "dqx_mm", "dqy_mm")
"""The step's increment Delta q."""


@dataclass
class ScanResult:
    """A finished scan: its timeline, the path, and how the QPs were solved."""

    scenario: Scenario
    timeline: dict[str, list[float | int | str]] = field(default_factory=dict)
    counts: SolveCounts = field(default_factory=SolveCounts)
    done: bool = False
    problems: list[object] = field(default_factory=list)
    """The QPs of the scan, when ``keep_problems`` was asked (for solver tests)."""
    stopped_by: str = ""
    """Why the scan stopped before its path was done or max_steps reached ('' if it did not)."""
    wall_time_s: float = 0.0
    """How long the scan loop took on the wall clock."""

    def column(self, name: str) -> np.ndarray:
        return np.asarray(self.timeline[name])

    def q(self) -> FloatArray:
        """The commanded configuration after each step (steps, 5)."""
        return np.column_stack([self.column(c) for c in Q_COLUMNS]).reshape(-1, 5)

    def dq(self) -> FloatArray:
        """The increment of each step (steps, 5)."""
        return np.column_stack([self.column(c) for c in DQ_COLUMNS]).reshape(-1, 5)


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


class Plant(Protocol):
    """The robot a scan runs on: in process (:class:`KinematicSim`) or a twin over zenoh."""

    def measure(self) -> Measurement: ...
    def command(self, q_cmd: FloatArray) -> None: ...
    def true_q(self) -> FloatArray: ...
    def desired_in_image(self, t_d: FloatArray) -> FloatArray: ...
    def normal_estimate(self) -> FloatArray: ...
    def close(self) -> None: ...


def make_plant(scenario: Scenario) -> Plant:
    """The plant that ``sim.transport`` names."""
    if scenario.config.sim.transport == "bridge":
        from octscan.sim.bridge_plant import BridgePlant

        return BridgePlant(scenario)
    return KinematicSim(scenario)


@dataclass(frozen=True)
class Sensed:
    """What the controller believes after a step's motion (for Algorithm 1's line 14)."""

    n: FloatArray
    s_px: FloatArray
    contact: ContactState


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
        return Sensed(self.meas.n, self.meas.s_px, self.meas.contact)

    def normal(self) -> FloatArray:
        return self.plant.normal_estimate()

    def model(self, q_cmd: FloatArray) -> ProbeKinematics:
        return self.scenario.model.probe(q_cmd)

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


def make_sensing(scenario: Scenario, plant: Plant | None = None) -> Sensing:
    """The sensing that ``perception.mode`` (and ``sim.transport``) name."""
    if scenario.config.perception.mode == "images":
        if plant is not None:
            raise ValueError("perception.mode images runs on the twin's images, not on a Plant")
        from octscan.sim.image_sensing import ImageSensing

        return ImageSensing(scenario)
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
        result = _run(scenario, used, keep_problems)
        result.wall_time_s = time.perf_counter() - start
        return result
    finally:
        if own:
            used.close()


class ScanStepper:
    """Algorithm 1 one step at a time, on any :class:`Sensing`.

    ``sim run`` loops it as fast as it goes; the service calls :meth:`step` from its control
    thread at the sensor rate, between which it may pause or abort. Each step: the QP on the
    current observations, the command, the observations after the motion, Algorithm 1's
    thresholds on the estimates (line 14), and a timeline row on the ground truth.
    """

    def __init__(self, scenario: Scenario, sensing: Sensing, keep_problems: bool = False) -> None:
        cfg = scenario.config
        self.scenario = scenario
        self.sensing = sensing
        self.keep_problems = keep_problems
        self.controller = Controller(
            scenario.controller, VerifiedQpSolver(scenario.osqp, scenario.tolerances)
        )
        self.progress = ScanProgress(
            len(scenario.path_axis_mm), scenario.thresholds, cfg.control.initial_positioning_steps
        )
        self.q_cmd = scenario.q_initial.copy()
        self.result = ScanResult(scenario=scenario, timeline={c: [] for c in TIMELINE_COLUMNS})
        self.sensed = sensing.initial()
        self.steps = 0
        self.last: ControlStep | None = None
        """The last step's controller output (Delta q, the QP and its solution)."""

    @property
    def finished(self) -> bool:
        """The path is done, the step budget spent, or a step could not be solved."""
        r = self.result
        return (
            self.progress.done
            or bool(r.stopped_by)
            or self.steps >= self.scenario.config.control.max_steps
        )

    def step(self) -> dict[str, float | int | str] | None:
        """One step; returns its timeline row (None if finished or the QP failed)."""
        if self.finished:
            return None
        sensing, progress, result = self.sensing, self.progress, self.result
        path = self.scenario.path_axis_mm
        m_true = self.scenario.plane.m
        mode = progress.mode
        k = progress.k
        t_d = path[k]
        m_est = sensing.normal()
        sensed = self.sensed
        obs = Observation(
            model=sensing.model(self.q_cmd),
            n=sensed.n,
            s_m_px=sensed.s_px,
            p_d_px=sensing.desired_px(k),
            m=m_est,
            contact=sensed.contact,
        )
        try:
            out = self.controller.step(obs)
        except SolverError as exc:
            # Nothing moves on a QP that could not be built from finite data; the steps run so
            # far are kept and the reason is reported.
            result.stopped_by = str(exc)
            return None
        self.last = out
        if self.keep_problems:
            result.problems.append(out.problem)
        self.q_cmd = self.q_cmd + out.dq
        sensing.command(self.q_cmd)
        sensed = self.sensed = sensing.sense(self.q_cmd, out.dq)
        # The controller's estimates of its errors, for Algorithm 1 (line 14).
        p_d_est = sensing.desired_px(k)
        held = progress.finish_step(
            abs(float(sensed.n @ m_est)),
            float(np.linalg.norm(sensed.s_px - p_d_est)),
            sensed.contact is ContactState.CONTACT,
        )
        # Ground truth for the metrics.
        true = sensing.truth(k)
        err = true.t_c0_mm - t_d
        values: dict[str, float | int | str] = {
            "step": self.steps,
            "mode": mode.value,
            "k": k,
            "contact_state": int(true.contact),
            "contact_detected": int(sensed.contact),
            "eta_mm": out.eta_mm,
            "thresholds_held": int(held),
            "solver": out.solution.source,
            "osqp_iterations": out.solution.osqp_iterations,
            "step_ms": out.step_time_s * 1e3,
            "solve_ms": out.solution.solve_time_s * 1e3,
            "orientation_err": abs(float(true.n @ m_true)),
            "image_err_px": float(np.linalg.norm(true.s_px - true.p_d_px)),
            "depth_err_mm": abs(float(m_true @ err)),
            "err3d_mm": float(np.linalg.norm(err)),
            "gap_mm": true.gap_mm,
            "pushed_mm": true.pushed_mm,
            "true_qx_mm": float(true.true_q[3]),
            "true_qy_mm": float(true.true_q[4]),
            "s_u_px": float(true.s_px[0]),
            "s_v_px": float(true.s_px[1]),
            "pd_u_px": float(true.p_d_px[0]),
            "pd_v_px": float(true.p_d_px[1]),
        }
        for name in PERCEPTION_COLUMNS:
            values[name] = true.perception.get(name, math.nan)
        for names, vector in (
            (Q_COLUMNS, self.q_cmd),
            (DQ_COLUMNS, out.dq),
            (("t_x_mm", "t_y_mm", "t_z_mm"), true.t_c0_mm),
            (("td_x_mm", "td_y_mm", "td_z_mm"), t_d),
            (("n_x", "n_y", "n_z"), true.n),
        ):
            values.update(zip(names, map(float, vector), strict=True))
        row = result.timeline
        for name in TIMELINE_COLUMNS:
            row[name].append(values[name])
        self.steps += 1
        result.counts = self.controller.solver.counts
        result.done = progress.done
        return values


def _run(scenario: Scenario, sensing: Sensing, keep_problems: bool) -> ScanResult:
    stepper = ScanStepper(scenario, sensing, keep_problems)
    while stepper.step() is not None:
        pass
    return stepper.result


def tracking_mask(result: ScanResult) -> np.ndarray:
    """Boolean mask of the tracking steps."""
    return result.column("mode") == Mode.TRACKING.value
