"""The path check before a scan: which stretches of a drawn path the robot can reach, and why not.

A dry run of the scan's own controller (Algorithm 1, the QP of eq. (6) with its visibility rows,
eq. (20), and actuator bounds, eq. (8)) on the kinematic model with the configured model errors
as its margin: the controller keeps the model (its Jacobians at the commanded q), while the true
robot it drives carries the errors the scan's robot has (:mod:`octscan.scan.perturbed_model`:
backlash, J_c scale and rotation, bending and probe lengths, camera intrinsics, as
:func:`octscan.world.model_errors.model_errors` reads them from ``sim.*``: none in
``perception.mode: model``, the twin's in ``perception.mode: images``). No measurement noise
(``perception.mode: model`` on that robot's ground truth), the tissue is ``sim.tissue`` as
configured except that the images mode sees a rigid one as penetrable (:func:`dry_run_tissue`),
the start is ``scenario.q_initial`` (the current configuration). It runs in
process, step after step, as fast as it goes. ``errors=NO_MODEL_ERRORS`` gives the check on the
ideal model (the true robot is the model).

Each desired point k is *reachable* when a step aimed at it ends with Algorithm 1's thresholds
held (line 14: |n.m| < e_o,t, e_i < e_i,t, contact). A point still not reached after
``max_steps_per_point`` steps aimed at it (not counting the initial positioning) is
*unreachable*; its reason is what held the controller back over its last steps, in the words of
:func:`octscan.control.holding_back.holding_back` (a stalled scan's reason is the same words):

1. a joint at the end of its range whose bound is active in the QP: ``joint limit: q_x min``;
2. an active visibility row (eq. 20): ``visibility: the probe leaves the rectangle (left edge)``;
3. otherwise the thresholds that failed at the last step: ``orientation not reached
   (|n.m| > e_o,t)``, ``image position not reached (e_i > e_i,t)``, ``no contact``.

The check then goes on with the next point from the configuration the robot is stuck at, as if
the surgeon had skipped the point: a fresh :class:`~octscan.scan.stepper.ScanStepper` on the rest of
the path, started there, without a second initial positioning. Algorithm 1 itself skips only
the points whose desired position in the current image is outside the visibility rectangle
(their verdict is its reason, ``outside the visibility rectangle (right edge)``); a real scan
stays at any other unreachable point, so the verdicts after one are those of a scan resumed
past it. Consecutive points with the same verdict and reason merge into
stretches (:class:`Stretch`) for the console to shade.

Held at a visibility edge, the dry run plans and plays the lift-and-reconfigure the scan makes
(``control.visibility_reconfigure``, scan/edge_reconfigure.py): the same SLSQP search, bounded
by the same count of iterations (``control.visibility_search_max_iterations``, not a time, so
that the verdicts are the same on any machine). Its steps count against no point's budget (a
point is decided once Algorithm 1 resumes); the points it passes over are skipped with their
reason. The resumed segments keep what the earlier ones' searches found nothing in, as the
scan's one stepper would (:meth:`EdgeReconfigurer.carry_from`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from octscan.config import Config
from octscan.control.contact_state import ContactState
from octscan.control.holding_back import (
    QP_ROW_NAMES,  # noqa: F401  (re-exported: the telemetry's test, the stillness words)
    REASON_VISIBILITY,  # noqa: F401
    REASON_WINDOW_STEPS,
    VISIBILITY_EDGES,  # noqa: F401
    active_rows,
    failed_thresholds,
    holding_back,
    limiting_rows,
)
from octscan.errors import ConfigError
from octscan.scan.edge_reconfigure import MODE_RECONFIGURE, EdgeReconfigurer
from octscan.scan.kinematic_sim import KinematicSim
from octscan.scan.perturbed_model import plant_scenario, true_path_mm
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import PlantPoseSensing
from octscan.scan.stepper import ScanStepper
from octscan.types import FloatArray
from octscan.world.model_errors import ModelErrors, model_errors


@dataclass(frozen=True)
class PointCheck:
    """The verdict on one desired point, from the last step aimed at it."""

    k: int
    """Index of the point in the path."""
    reachable: bool
    reason: str
    """'' when reachable; see the module docstring."""
    steps_spent: int
    """Steps aimed at this point (the initial positioning included for the first one)."""
    limiting: tuple[str, ...]
    """QP rows active in at least half of the point's last steps (``q_x_min``, ...)."""
    failed: tuple[str, ...]
    """Thresholds not held at the last step: ``orientation``, ``image``, ``contact``."""
    orientation_err: float
    """|n.m| after the last step (dimensionless)."""
    image_err_px: float
    """|s - p_d| after the last step [px]."""
    contact: bool
    """Contact (state III) after the last step."""
    q_end: tuple[float, ...]
    """The commanded q after the last step [rad, rad, mm, mm, mm]."""
    pushed_mm: float = float("nan")
    """How far the model put the sheath past the rigid tissue after the last step [mm] (the
    tissue absorbed it by deflecting the instrument; 0 when it did not, NaN when undecided)."""


@dataclass(frozen=True)
class Stretch:
    """Consecutive path points with the same verdict, ``first``..``last`` inclusive."""

    first: int
    last: int
    reachable: bool
    reason: str
    """'' when reachable."""


@dataclass(frozen=True)
class PathCheck:
    """The path check of one drawn path."""

    stretches: list[Stretch]
    """Cover the path's points exactly once, in order."""
    reachable_fraction: float
    """Reachable points over all points."""
    steps: int
    """Controller steps of the dry run."""
    wall_time_s: float
    """How long the check took on the wall clock [s]."""
    real_time_s: float
    """How long the same steps take on the robot, one per ``twin.control_period_s`` [s]."""
    per_point: list[PointCheck] = field(default_factory=list)
    """One entry per path point, in order."""
    reconfigurations: int = 0
    """Lift-and-reconfigures the dry run planned and played at a visibility edge, as the scan
    makes them (``control.visibility_reconfigure``)."""

    def to_json(self) -> dict[str, Any]:
        """The check as JSON-ready data (for the console)."""
        return asdict(self)


@dataclass
class _PointSteps:
    """What the dry run saw at one point so far."""

    steps: int = 0
    last_rows: list[tuple[str, ...]] = field(default_factory=list)
    """Active QP rows of each of the last steps (at most REASON_WINDOW_STEPS)."""
    q_end: FloatArray = field(default_factory=lambda: np.zeros(5))
    orientation_err: float = float("nan")
    image_err_px: float = float("nan")
    contact: bool = False
    pushed_mm: float = float("nan")


def check_path(
    scenario: Scenario,
    max_steps_per_point: int = 40,
    max_total_steps: int | None = None,
    time_budget_s: float | None = None,
    errors: ModelErrors | None = None,
) -> PathCheck:
    """Predict which stretches of ``scenario``'s path are reachable (see the module docstring).

    Args:
        scenario: the scan's scenario (its path, start ``q_initial``, controller, thresholds).
        max_steps_per_point: steps aimed at one point (after the initial positioning) before it
            is declared unreachable and skipped.
        max_total_steps: stop the dry run after this many steps; the points not decided by then
            come back unreachable, "not checked". None: no limit besides the per-point one.
        time_budget_s: stop the dry run after this long on the wall clock, the same way (a
            check that must answer in time). None: no limit.
        errors: the true robot's model errors; None: the scan's configured ones
            (:func:`~octscan.world.model_errors.model_errors`); ``NO_MODEL_ERRORS``: the ideal
            model.

    Raises:
        ConfigError: for a step budget below 1.
    """
    if max_steps_per_point < 1:
        raise ConfigError("max_steps_per_point", f"must be >= 1, got {max_steps_per_point}")
    if max_total_steps is not None and max_total_steps < 1:
        raise ConfigError("max_total_steps", f"must be >= 1, got {max_total_steps}")
    start_time = time.perf_counter()
    n_points = len(scenario.path_axis_mm)
    initial_steps = scenario.config.control.initial_positioning_steps
    budget = (
        max_total_steps
        if max_total_steps is not None
        else initial_steps + n_points * max_steps_per_point
    )
    errors = model_errors(scenario.config) if errors is None else errors
    path_mm = true_path_mm(scenario, errors)
    verdicts: list[PointCheck] = []
    q_now = np.asarray(scenario.q_initial, dtype=float).copy()
    steps = 0
    stopped = ""
    seen = _PointSteps()
    earlier: tuple[int, EdgeReconfigurer] | None = None
    segments: list[ScanStepper] = []
    model_mode = scenario.config.perception.mode == "model"
    while len(verdicts) < n_points and not stopped:
        first = len(verdicts)
        segment = _segment(scenario, path_mm, first, q_now, budget, first == 0, errors)
        plant = KinematicSim(plant_scenario(segment, errors))
        # Eq. (20) on the commanded q's point as well, as the scan's controller holds it in
        # model mode (controller.Observation.s_command_px); the images mode's has none.
        sensing = PlantPoseSensing(segment, plant, command_point=model_mode)
        stepper = ScanStepper(segment, sensing)
        if stepper.reconfigurer is not None:
            if earlier is not None:  # the scan's own would remember its searches
                stepper.reconfigurer.carry_from(earlier[1], first - earlier[0])
            earlier = (first, stepper.reconfigurer)
        segments.append(stepper)
        free_steps = initial_steps if first == 0 else 0
        seen = _PointSteps()
        while not stopped:
            _add_skipped(verdicts, first, stepper.progress.skipped)
            if stepper.progress.done or len(verdicts) == n_points:
                break
            local_k = stepper.progress.k
            row = stepper.step()
            if row is None or stepper.last is None:
                why = stepper.result.stopped_by or "no step left"
                stopped = f"not checked (the dry run stopped: {why})"
                break
            steps += 1
            k = first + local_k
            if row["mode"] == MODE_RECONFIGURE:
                # A lift-and-reconfigure's step (held at a visibility edge): no step aimed at
                # the point, none of its budget; the point is decided once Algorithm 1 resumes.
                if stepper.progress.k != local_k or stepper.progress.done:
                    _add_skipped(verdicts, first, stepper.progress.skipped)  # passed over
                    seen, free_steps = _PointSteps(), 0
                stopped = _out_of_budget(steps, budget, start_time, time_budget_s)
                continue
            _record(seen, stepper.last.solution.y, stepper.q_cmd, row)
            progress = stepper.progress
            if progress.k != local_k or progress.done:
                if local_k in progress.skipped:  # moved out of the rectangle while aimed at
                    verdicts.append(_unchecked(k, progress.skipped[local_k], seen.steps))
                else:
                    verdicts.append(_verdict(scenario, k, seen, progress.reached[local_k]))
                _add_skipped(verdicts, first, progress.skipped)
                seen = _PointSteps()
                free_steps = 0
                if progress.done or len(verdicts) == n_points:
                    break
            elif seen.steps - free_steps >= max_steps_per_point:
                verdicts.append(_verdict(scenario, k, seen, False))
                q_now = stepper.q_cmd.copy()
                break  # resume past it, from where the robot is stuck
            stopped = _out_of_budget(steps, budget, start_time, time_budget_s)
    open_k = len(verdicts)  # the point the dry run was at when it stopped, if it did
    for k in range(open_k, n_points):
        verdicts.append(_unchecked(k, stopped, seen.steps if k == open_k else 0))
    wall = time.perf_counter() - start_time
    reachable = sum(v.reachable for v in verdicts)
    return PathCheck(
        stretches=stretches_of(verdicts),
        reachable_fraction=reachable / n_points,
        steps=steps,
        wall_time_s=wall,
        real_time_s=steps * scenario.config.twin.control_period_s,
        per_point=verdicts,
        reconfigurations=sum(len(s.result.reconfigurations) for s in segments),
    )


def _out_of_budget(steps: int, budget: int, start_time: float, time_budget_s: float | None) -> str:
    """Why the dry run stops here ('' while its step and time budgets last)."""
    if steps >= budget:
        return f"not checked (the step budget of {budget} steps ran out)"
    if time_budget_s is not None and time.perf_counter() - start_time >= time_budget_s:
        return f"not checked (the check's time budget of {time_budget_s:g} s ran out)"
    return ""


def not_checked(n_points: int, reason: str, wall_time_s: float) -> PathCheck:
    """A check that decided no point (it could not run, or gave no answer in time)."""
    verdicts = [_unchecked(k, reason, 0) for k in range(n_points)]
    return PathCheck(stretches=stretches_of(verdicts), reachable_fraction=0.0, steps=0,
                     wall_time_s=wall_time_s, real_time_s=0.0, per_point=verdicts)  # fmt: skip


_scenarios: dict[str, Scenario] = {}
"""The service's scenario by its config, in a path-check worker (built once per config)."""


def check_in_worker(config: dict[str, Any], path: Any, time_budget_s: float) -> dict[str, Any]:
    """The path check of ``path`` (a ScanPath) on the scenario of ``config``, as JSON.

    ``config`` is the service's config as JSON; this runs in the service's path-check worker
    process (octscan.workers), which keeps the scenario built for it.
    """
    import json

    from octscan.scan.scan_path import scan_scenario
    from octscan.scan.scenario import build_scenario

    key = json.dumps(config, sort_keys=True)
    base = _scenarios.get(key)
    if base is None:
        _scenarios.clear()
        base = _scenarios[key] = build_scenario(Config.model_validate(config))
    if path is None:  # the worker's warm-up: the scenario, and a few steps of a dry run
        path = scan_path_of(base)
        return check_path(scan_scenario(base, path), max_total_steps=5).to_json()
    return check_path(scan_scenario(base, path), time_budget_s=time_budget_s).to_json()


def scan_path_of(base: Scenario) -> Any:
    """The preset circle drawn at the scenario's start (a path every config has)."""
    from octscan.scan.scan_path import build_path, preset_points

    points = preset_points(base, "circle", base.q_initial)
    return build_path(base, points, base.q_initial, None)


def stretches_of(points: list[PointCheck]) -> list[Stretch]:
    """Merge consecutive points with the same verdict and reason."""
    out: list[Stretch] = []
    for p in points:
        if out and out[-1].reachable == p.reachable and out[-1].reason == p.reason:
            out[-1] = replace(out[-1], last=p.k)
        else:
            out.append(Stretch(first=p.k, last=p.k, reachable=p.reachable, reason=p.reason))
    return out


def dry_run_tissue(config: Config) -> str:
    """The dry run's tissue: as configured, but a rigid one is penetrable in images mode.

    A rigid tissue (:func:`octscan.world.contact_model.rest_on_surface`) takes the sheath the
    model would put into it by moving the lens back onto the surface: the B-scans and the ground
    truth see the lens there. The images mode's probe, though, is the kinematic model registered
    on the markers (:mod:`octscan.perception.registration`), and the twin draws the instrument
    at its kinematic pose (twin/sensors.py: the deflection moves no pixel), so what the
    controller sees of the probe is where its kinematics put it, even pressed into the tissue.
    In ``perception.mode: model`` the controller senses the lens on the surface. The dry run,
    whose controller senses its plant's probe, therefore takes the tissue as penetrable in images
    mode: contact where the sheath touches or is pressed in, the probe at its kinematic pose
    (docs/interpretations.md, the path check's margin).
    """
    tissue = config.sim.tissue
    if config.perception.mode == "images" and tissue == "rigid":
        return "penetrable"
    return tissue


def dry_run_config(
    config: Config, max_steps: int, positioning: bool, errors: ModelErrors | None = None
) -> Config:
    """The config of the dry run: the model errors ``errors`` (None: none), no noise, in process.

    The errors are set explicitly on the ``sim.*`` keys (the in-process plant reads its backlash
    and J_c errors there); with none they are left at null, which ``perception.mode: model``
    reads as none (octscan.world.model_errors). The tissue is :func:`dry_run_tissue`'s; no
    sub-points between the desired points. Without ``positioning`` the initial positioning is
    left out (a scan resumed mid-path).
    """
    e = errors
    sim = config.sim.model_copy(
        update={
            "normal_noise_cone_deg": 0.0,
            "image_noise_px": 0.0,
            "backlash_bending_tendon_mm": None if e is None else e.backlash_bending_tendon_mm,
            "backlash_endoscope_tendon_mm": None if e is None else e.backlash_endoscope_tendon_mm,
            "jc_scale_error": None if e is None else e.jc_scale_error,
            "jc_rotation_error_deg": None if e is None else e.jc_rotation_error_deg,
            "bending_length_error_mm": None if e is None else e.bending_length_error_mm,
            "probe_length_error_mm": None if e is None else e.probe_length_error_mm,
            "focal_error_ratio": None if e is None else e.focal_error_ratio,
            "principal_point_error_px": None if e is None else list(e.principal_point_error_px),
            "transport": "inprocess",
            "tissue": dry_run_tissue(config),
        }
    )
    control = config.control.model_copy(
        # No stall watch: the check gives each point a step budget of its own. The
        # lift-and-reconfigure as the scan's config says (the live loop makes it too, its search
        # in a worker): the same search, bounded by control.visibility_search_max_iterations.
        update={"max_steps": max(1, max_steps), "stall_timeout_s": math.inf}
        | ({} if positioning else {"initial_positioning_steps": 0})
    )
    perception = config.perception.model_copy(update={"mode": "model"})
    # One step per desired point, as the paper: the verdicts are per point, and sub-points for
    # path.bscan_spacing_mm (control/sub_points.py) would make the check ten times as long.
    path = config.path.model_copy(update={"bscan_spacing_mm": config.path.spacing_mm})
    return config.model_copy(
        update={"sim": sim, "control": control, "perception": perception, "path": path}
    )


def _segment(
    scenario: Scenario,
    path_mm: FloatArray,
    first: int,
    q_start: FloatArray,
    max_steps: int,
    positioning: bool,
    errors: ModelErrors,
) -> Scenario:
    """The scan of ``path_mm`` (the true path) from point ``first`` on, started at ``q_start``.

    The controller's parameters (weights, eta, rectangle, limits) stay the scan's own.
    """
    sheath = scenario.config.robot.sheath_radius_mm
    return replace(
        scenario,
        config=dry_run_config(scenario.config, max_steps, positioning, errors),
        path_axis_mm=path_mm[first:],
        path_surface_mm=path_mm[first:] - sheath * scenario.plane.m,
        q_initial=q_start.copy(),
    )


def _record(
    seen: _PointSteps, y: FloatArray, q_cmd: FloatArray, row: dict[str, float | int | str]
) -> None:
    """Add one step aimed at the point (its duals y, the q after it, its row) to ``seen``."""
    seen.steps += 1
    seen.last_rows.append(active_rows(y))
    del seen.last_rows[:-REASON_WINDOW_STEPS]
    seen.q_end = q_cmd.copy()
    # The row's errors are the ground truth's; on the noiseless ideal model they equal the
    # estimates Algorithm 1 tested.
    seen.orientation_err = float(row["orientation_err"])
    seen.image_err_px = float(row["image_err_px"])
    seen.contact = int(row["contact_detected"]) == ContactState.CONTACT
    seen.pushed_mm = float(row["pushed_mm"])


def _verdict(scenario: Scenario, k: int, seen: _PointSteps, reached: bool) -> PointCheck:
    limiting = limiting_rows(seen.last_rows)
    failed = failed_thresholds(
        scenario.thresholds, seen.orientation_err, seen.image_err_px, seen.contact
    )
    limits = scenario.controller.limits
    reason = (
        ""
        if reached
        else holding_back(seen.q_end, limits.q_min, limits.q_max, limiting, failed, seen.steps)
    )
    return PointCheck(
        k=k,
        reachable=reached,
        reason=reason,
        steps_spent=seen.steps,
        limiting=limiting,
        failed=failed,
        orientation_err=seen.orientation_err,
        image_err_px=seen.image_err_px,
        contact=seen.contact,
        q_end=tuple(float(v) for v in seen.q_end),
        pushed_mm=seen.pushed_mm,
    )


def _add_skipped(verdicts: list[PointCheck], first: int, skipped: dict[int, str]) -> None:
    """Append the verdicts of the points the dry run skipped next (ScanProgress.skip).

    Their desired position was outside the visibility rectangle; ``skipped`` is by local index,
    the segment's points counted from ``first``.
    """
    while len(verdicts) - first in skipped:
        verdicts.append(_unchecked(len(verdicts), skipped[len(verdicts) - first], 0))


def _unchecked(k: int, reason: str, steps_spent: int) -> PointCheck:
    """A point the dry run did not decide (``steps_spent`` on it before it stopped)."""
    nan = float("nan")
    return PointCheck(
        k=k,
        reachable=False,
        reason=reason,
        steps_spent=steps_spent,
        limiting=(),
        failed=(),
        orientation_err=nan,
        image_err_px=nan,
        contact=False,
        q_end=(),
    )
