"""Algorithm 1 one step at a time: the closed loop of every scan.

``sim run``, the service's scans, its path check and its replay all loop :class:`ScanStepper`.
Per step: the QP on the current observations, Delta q accumulated into the commanded q, the
command, the observations after the motion, Algorithm 1's thresholds on the controller's own
estimates (line 14), and a timeline row on the ground truth (the metrics), each step measured
after its motion against the desired point it aimed at.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from octscan.control.contact_state import ContactState
from octscan.control.controller import Controller, ControlStep, Observation
from octscan.control.holding_back import active_rows, failed_thresholds, holding_back
from octscan.control.limits.visibility import outside_reason
from octscan.control.sub_points import SubPointProgress, desired_point
from octscan.control.verified_solver import VerifiedQpSolver
from octscan.errors import SolverError
from octscan.scan.edge_reconfigure import (
    MODE_PLANNING,
    MODE_RECONFIGURE,
    EdgeReconfigurer,
    qp_params,
)
from octscan.scan.reconfigure_planner import Planner
from octscan.scan.result import (
    DQ_COLUMNS,
    PERCEPTION_COLUMNS,
    Q_COLUMNS,
    TIMELINE_COLUMNS,
    ScanResult,
)
from octscan.scan.scenario import Scenario, lens_step_bound_mm
from octscan.scan.sensing import Sensed, Sensing
from octscan.scan.stall import StallWatch, stall_steps
from octscan.types import FloatArray


class ScanStepper:
    """Algorithm 1 one step at a time, on any :class:`Sensing`.

    ``sim run`` loops it as fast as it goes; the service calls :meth:`step` from its control
    thread at the sensor rate, between which it may pause or abort. Each step: the QP on the
    current observations, the command, the observations after the motion, Algorithm 1's
    thresholds on the estimates (line 14), and a timeline row on the ground truth.
    """

    def __init__(
        self,
        scenario: Scenario,
        sensing: Sensing,
        keep_problems: bool = False,
        clock: Callable[[], float] | None = None,
        reconfigure: bool | None = None,
        planner: Planner | None = None,
    ) -> None:
        """Algorithm 1 on ``scenario``'s path, observed through ``sensing``.

        ``clock`` [s]: the stall watch's (``control.stall_timeout_s``); default the simulated
        time, steps x ``twin.control_period_s``. The live controller gives its own clock.
        ``reconfigure``: the lift-and-reconfigure at a visibility edge; default
        ``control.visibility_reconfigure`` (the live loop passes False: its plan is no
        real-time computation).
        """
        cfg = scenario.config
        self.scenario = scenario
        self.sensing = sensing
        self.keep_problems = keep_problems
        self.controller = Controller(
            qp_params(scenario), VerifiedQpSolver(scenario.osqp, scenario.tolerances)
        )
        # The desired point advances by at most path.bscan_spacing_mm (control/sub_points.py).
        self.progress = SubPointProgress(
            scenario.path_axis_mm, scenario.thresholds, cfg.control.initial_positioning_steps,
            cfg.path.bscan_spacing_mm,
        )  # fmt: skip
        self.lens_step_bound_mm = lens_step_bound_mm(cfg)  # with the sub-points (images mode)
        self.q_cmd = scenario.q_initial.copy()
        self.result = ScanResult(scenario=scenario, timeline={c: [] for c in TIMELINE_COLUMNS})
        self.sensed = sensing.initial()
        self.steps = 0
        self.planning_steps = 0
        """Steps held while a reconfiguration's search ran (:meth:`_planning_step`)."""
        self.last: ControlStep | None = None
        """The last step's controller output (Delta q, the QP and its solution)."""
        period_s = cfg.twin.control_period_s
        self.stall = StallWatch(
            cfg.control.stall_timeout_s,
            clock if clock is not None else (lambda: self.steps * period_s),
            min_steps=stall_steps(cfg.control.stall_timeout_s, period_s),
        )
        """No progress on k for ``control.stall_timeout_s``, of the clock and of steps at the
        control period: the scan ends, stalled."""
        if reconfigure is None:
            reconfigure = cfg.control.visibility_reconfigure
        self.reconfigurer = EdgeReconfigurer(scenario, sensing, planner) if reconfigure else None
        """Held at a visibility edge: the lift-and-reconfigure (scan/edge_reconfigure.py)."""
        if self.reconfigurer is not None:
            self.result.reconfigurations = self.reconfigurer.records
        self._skip_outside()

    def _command_px(self) -> np.ndarray | None:
        """Where the commanded q puts the probe in the image (controller.Observation).

        If the sensing can say: model mode the model at the command, images mode None.
        """
        of_sensing = getattr(self.sensing, "command_px", None)
        return None if of_sensing is None else of_sensing(self.q_cmd)

    def _surface_point_mm(self) -> np.ndarray:
        """The push bound's point of the tissue surface (controller.Observation)."""
        of_sensing = getattr(self.sensing, "surface_point_mm", None)
        if of_sensing is None:
            return self.scenario.plane.point_mm
        return np.asarray(of_sensing(self.q_cmd), dtype=float)

    def _desired_px(self, k: int, fraction: float) -> np.ndarray:
        """The desired sub-point in the image: between the images of points k-1 and k."""
        if fraction >= 1.0 or k == 0:
            return self.sensing.desired_px(k)
        pair = np.array([self.sensing.desired_px(k - 1), self.sensing.desired_px(k)])
        return desired_point(pair, 1, fraction)

    @property
    def moving_steps(self) -> int:
        """The steps that count against ``control.max_steps``.

        All but those held while a reconfiguration's search ran in a worker (each bounded by
        ``service.reconfigure_plan_budget_s``; their number depends on the machine, not on the
        path).
        """
        return self.steps - self.planning_steps

    @property
    def finished(self) -> bool:
        """The path is done, stalled, the step budget spent, or a step could not be solved."""
        return self.progress.done or bool(self.result.stopped_by)

    def step(self) -> dict[str, float | int | str] | None:
        """One step; returns its timeline row (None if finished or the QP failed)."""
        if self.finished:
            return None
        if self.reconfigurer is not None and self.reconfigurer.planning:
            return self._planning_step()
        if self.reconfigurer is not None and self.reconfigurer.playing:
            return self._reconfigure_step()
        sensing, progress, result = self.sensing, self.progress, self.result
        mode = progress.mode
        k, fraction, at_point = progress.k, progress.fraction, progress.at_point
        m_est = sensing.normal()
        sensed = self.sensed
        obs = Observation(
            model=sensing.model(self.q_cmd),
            n=sensed.n,
            s_m_px=sensed.s_px,
            p_d_px=self._desired_px(k, fraction),
            m=m_est,
            contact=sensed.contact,
            q_command=self.q_cmd,
            s_command_px=self._command_px(),
            passing_check=bool(getattr(sensing, "moves_in_real_time", False)),
            penetration_mm=sensed.penetration_mm,
            lens_step_bound_mm=self.lens_step_bound_mm,
            # The push bound's surface: the scene's plane, the one the path lies on (model mode)
            # and the drawn path is back-projected onto (images mode); a sensing may move it
            # (sensing.PlantPoseSensing, the path check's dry run).
            surface_point_mm=self._surface_point_mm(),
            surface_normal=self.scenario.plane.m,
            model_at=self.scenario.model.probe,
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
        p_d_est = self._desired_px(k, fraction)
        estimates = (
            abs(float(sensed.n @ out.m)),
            float(np.linalg.norm(sensed.s_px - p_d_est)),
            sensed.contact is ContactState.CONTACT,
        )
        held = progress.finish_step(*estimates)
        control_fields: dict[str, float | int | str] = {
            "mode": mode.value,
            "eta_mm": out.eta_mm,
            "solver": out.solution.source,
            "osqp_iterations": out.solution.osqp_iterations,
            "step_ms": out.step_time_s * 1e3,
            "solve_ms": out.solution.solve_time_s * 1e3,
        }
        values = self._record(k, fraction, at_point, sensed, held, out.dq, control_fields)
        self.steps += 1
        self._skip_outside()
        result.counts = self.controller.solver.counts
        result.done = progress.done
        positioning = progress.step_index <= progress.initial_steps
        rows = active_rows(out.solution.y)
        stalled = self.stall.step(progress.k, rows, positioning)
        if self.reconfigurer is not None and not progress.done and not positioning:
            self.reconfigurer.after_step(
                self.steps, progress, self.q_cmd, out.m, rows, self._outside_reason
            )
        budget_spent = self.moving_steps >= self.scenario.config.control.max_steps
        if not progress.done and (stalled or budget_spent):
            self._stop_unfinished(stalled, failed_thresholds(progress.thresholds, *estimates))
        return values

    def _planning_step(self) -> dict[str, float | int | str]:
        """The search for a lift-and-reconfigure runs (in a worker): hold, then poll it."""
        assert self.reconfigurer is not None
        return self._reconfigure_step(self.q_cmd, MODE_PLANNING)

    def _reconfigure_step(
        self, q_next: FloatArray | None = None, solver: str = MODE_RECONFIGURE
    ) -> dict[str, float | int | str]:
        """One step of a lift-and-reconfigure: its commanded q instead of the QP's."""
        assert self.reconfigurer is not None
        progress = self.progress
        k, fraction, at_point = progress.k, progress.fraction, progress.at_point
        if q_next is None:
            q_next = self.reconfigurer.next_q()
        dq = q_next - self.q_cmd
        self.q_cmd = q_next
        self.sensing.command(q_next)
        sensed = self.sensed = self.sensing.sense(q_next, dq)
        control_fields: dict[str, float | int | str] = {
            "mode": MODE_RECONFIGURE, "eta_mm": math.nan, "solver": solver,
            "osqp_iterations": 0, "step_ms": math.nan, "solve_ms": math.nan,
        }  # fmt: skip
        values = self._record(k, fraction, at_point, sensed, False, dq, control_fields)
        self.steps += 1
        self.stall.restart()
        if self.reconfigurer.planning:
            self.reconfigurer.poll(self.progress, self._outside_reason)
        elif not self.reconfigurer.playing:
            # At rest on the target: the smoothing term starts from 0, the points are tested.
            self.controller.dq_previous = np.zeros(5)
            self._skip_outside()
        if solver == MODE_PLANNING:
            self.planning_steps += 1
        if not progress.done and self.moving_steps >= self.scenario.config.control.max_steps:
            self._stop_unfinished(False, ())
        return values

    def _record(
        self,
        k: int,
        fraction: float,
        at_point: bool,
        sensed: Sensed,
        held: bool,
        dq: np.ndarray,
        control_fields: dict[str, float | int | str],
    ) -> dict[str, float | int | str]:
        """The step's timeline row on the ground truth, each step measured after its motion."""
        sensing = self.sensing
        t_d = desired_point(self.scenario.path_axis_mm, k, fraction)
        m_true = self.scenario.plane.m
        true = sensing.truth(k)
        if fraction < 1.0 and k > 0:
            p_d_true = desired_point(np.array([sensing.truth(k - 1).p_d_px, true.p_d_px]), 1,
                                     fraction)  # fmt: skip
            true = replace(true, p_d_px=p_d_true)
        err = true.t_c0_mm - t_d
        values: dict[str, float | int | str] = {
            "step": self.steps,
            "k": k,
            "at_point": int(at_point),
            "contact_state": int(true.contact),
            "contact_detected": int(sensed.contact),
            "thresholds_held": int(held),
            **control_fields,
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
            (DQ_COLUMNS, dq),
            (("t_x_mm", "t_y_mm", "t_z_mm"), true.t_c0_mm),
            (("td_x_mm", "td_y_mm", "td_z_mm"), t_d),
            (("n_x", "n_y", "n_z"), true.n),
        ):
            values.update(zip(names, map(float, vector), strict=True))
        row = self.result.timeline
        for name in TIMELINE_COLUMNS:
            row[name].append(values[name])
        return values

    def _skip_outside(self) -> None:
        """Skip the points whose desired position in the current image is outside the rectangle.

        The probe, which eq. (20) keeps inside, cannot reach them; aimed at one, the image task
        could only move the camera (docs/interpretations.md, visibility).
        """
        progress = self.progress
        rect = self.scenario.controller.visibility_rect_px
        while not progress.done:
            reason = outside_reason(self.sensing.desired_px(progress.k), rect)
            if not reason or self._reach_outside():
                break
            progress.skip(reason)
        self.result.skipped = dict(progress.skipped)
        self.result.done = progress.done

    def _outside_reason(self, k: int) -> str:
        """Why point k is outside the rectangle in the current image ('' if inside)."""
        return outside_reason(
            self.sensing.desired_px(k), self.scenario.controller.visibility_rect_px
        )

    def _reach_outside(self) -> bool:
        """A lift-and-reconfigure to the point outside (or a later one) started, if enabled."""
        reconfigurer, last = self.reconfigurer, self.last
        if reconfigurer is None or last is None:
            return False
        if reconfigurer.playing or reconfigurer.planning:
            return reconfigurer.planning
        return reconfigurer.reach_outside(
            self.steps, self.progress, self.q_cmd, last.m, self._outside_reason
        )

    def _stop_unfinished(self, stalled: bool, failed: tuple[str, ...]) -> None:
        """The path not done: stalled at point k, or the step budget spent; the reason says why."""
        progress, limits = self.progress, self.scenario.controller.limits
        why = holding_back(
            self.q_cmd, limits.q_min, limits.q_max, self.stall.limiting(), failed, self.steps
        )
        at = f"k = {progress.k} ({progress.n_points} points)"
        if stalled:
            what = f"stalled: no progress for {self.stall.stalled_for_s():.1f} s at {at}"
        else:
            budget = self.scenario.config.control.max_steps
            what = f"step budget (control.max_steps = {budget}) spent at {at}"
        self.result.stalled = True
        self.result.stopped_by = f"{what}: {why}"
