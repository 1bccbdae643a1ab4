"""When the scan is held at a visibility edge: plan and play a lift-and-reconfigure.

The scan stepper asks :class:`EdgeReconfigurer` after each QP step whether eq. (20) has held the
probe at the same point for ``control.visibility_hold_steps`` steps; if so it plans
(:func:`octscan.control.reconfigure.plan_reconfiguration`) a motion to the first reachable
desired point among the held one and the next ``control.visibility_lookahead_points`` (the
points passed over are skipped, :data:`REASON_UNREACHABLE`), and the stepper plays its commanded
q, one per step, instead of the QP. Algorithm 1 resumes at the target.

Where it runs: the search (SLSQP, a few ms to over a second; ``sim run`` reports the longest
as ``reconfigure_plan_ms_max``) is the :class:`~octscan.scan.reconfigure_planner.Planner`'s:
on the stepper's thread in ``sim run`` (:class:`~octscan.scan.reconfigure_planner.InlinePlanner`),
in a worker process for the live loop, which holds the robot and polls once per step until the
answer (:attr:`EdgeReconfigurer.planning`; docs/interpretations.md, "Lift and reconfigure").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from octscan.control.controller import ControllerParams
from octscan.control.reconfigure import EdgeHold, Reconfiguration, shrink_rect
from octscan.control.sub_points import SubPointProgress, desired_point
from octscan.scan.reconfigure_planner import InlinePlanner, Planner
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Sensing
from octscan.types import FloatArray

REASON_UNREACHABLE = "unreachable inside the visibility rectangle"
"""Why a point passed over by a reconfiguration is skipped: no configuration with the lens on
it, inside the rectangle, that the lift-and-reconfigure reaches (docs/interpretations.md)."""
IMAGES_MARGIN_PX = 6.0
"""perception.mode images: the motion is planned this far inside the rectangle (from the
registered q, the twin's lens stays within a few px of the model's when played open loop)."""
IMAGES_TARGET_MARGIN_PX = 2.0
"""perception.mode images: the target puts the lens this far inside that."""
IMAGES_QP_MARGIN_PX = 5.0
"""perception.mode images: eq. (20) holds the registered lens this far inside the rectangle
(:func:`qp_params`): the registered lens is off the true one in the image by up to ~1.5 px
while both markers are tracked and by up to ~5 px while one is lost (a 2 px margin let the
true lens 2.8 px out on the top edge 130, where marker 0 is lost for hundreds of steps)."""
MODE_RECONFIGURE = "reconfigure"
"""The timeline's mode of the steps that play a reconfiguration (no tracking steps)."""
MODE_PLANNING = "planning"
"""The timeline's solver of the steps held while a reconfiguration's search runs (live)."""


@dataclass(frozen=True)
class ReconfigureRecord:
    """One reconfiguration, for the report."""

    step: int
    k_held: int
    k_target: int
    steps: int
    plan_ms: float
    camera_move_mm: float
    alpha_move_rad: float


@dataclass(frozen=True)
class _Pending:
    """A search submitted: where the scan was held, and what its answer applies to."""

    step: int
    k_held: int
    j_held: int
    """The sub-point held at (control/sub_points.py)."""
    passed: int
    last: int
    q_cmd: FloatArray
    offset: FloatArray
    """The command's offset to the q the plan starts from (images mode: the registered q)."""


def qp_params(scenario: Scenario) -> ControllerParams:
    """The controller's parameters, in images mode with eq. (20)'s rectangle shrunk.

    By :data:`IMAGES_QP_MARGIN_PX` on each side; the metrics still measure against the
    configured rectangle.
    """
    params = scenario.controller
    if scenario.config.perception.mode != "images":
        return params
    return replace(params, visibility_rect_px=shrink_rect(params.visibility_rect_px,
                                                          IMAGES_QP_MARGIN_PX))  # fmt: skip


class EdgeReconfigurer:
    """The probe held at a visibility edge: plan a lift-and-reconfigure and play it."""

    def __init__(
        self, scenario: Scenario, sensing: Sensing | None = None, planner: Planner | None = None
    ) -> None:
        """``planner``: who runs the search (default: inline, on the caller's thread)."""
        cfg = scenario.config.control
        self.scenario = scenario
        self.sensing = sensing
        """Where the plan starts and aims in images mode: the registered q and the image."""
        self.images = scenario.config.perception.mode == "images" and sensing is not None
        self.planner: Planner = InlinePlanner() if planner is None else planner
        self._pending: _Pending | None = None
        """A search submitted and not answered yet (the robot held meanwhile)."""
        self.hold = EdgeHold(cfg.visibility_hold_steps)
        self.lookahead = cfg.visibility_lookahead_points
        self.lift_mm = cfg.home_lift_mm
        self.max_iterations = cfg.visibility_search_max_iterations
        self.records: list[ReconfigureRecord] = []
        self._steps: list[FloatArray] = []
        self._tried_until = -1
        self._failed_at: tuple[int, int] | None = None
        """The desired point (k, sub-point) a search from found nothing (not searched again)."""
        self._placed_at: tuple[int, int] | None = None
        """The desired point (k, sub-point) the last reconfiguration put the lens on."""
        """The last point of a lookahead that a plan found nothing in (not tried again)."""

    def carry_from(self, earlier: EdgeReconfigurer, offset: int) -> None:
        """Keep what ``earlier`` learnt, its path starting ``offset`` points before this one's.

        The path check resumes past an unreachable point with a fresh stepper on the rest of the
        path (scan/path_check.py), where the scan goes on with the same one: the points up to
        which a search found nothing are not tried again from :meth:`reach_outside`, as the
        scan would not; a point a reconfiguration put the lens on is not planned to again, nor
        a search made again from a point held at where one found nothing.
        """
        self._tried_until = max(self._tried_until, earlier._tried_until - offset)
        for name in ("_placed_at", "_failed_at"):
            at = getattr(earlier, name)
            if at is not None and at[0] >= offset:
                setattr(self, name, (at[0] - offset, at[1]))

    @property
    def planning(self) -> bool:
        r"""A search is under way: the stepper holds the robot and :meth:`poll`\ s each step."""
        return self._pending is not None

    @property
    def playing(self) -> bool:
        """A planned motion has steps left."""
        return bool(self._steps)

    def next_q(self) -> FloatArray:
        """The next step's commanded q."""
        return self._steps.pop(0)

    def after_step(
        self,
        step: int,
        progress: SubPointProgress,
        q_cmd: FloatArray,
        m: FloatArray,
        rows: tuple[str, ...],
        reason_of: Callable[[int], str],
    ) -> Reconfiguration | None:
        """After a QP step: if held at an edge, :meth:`reach` from there.

        Returns the plan (None if not held, or held with nothing reachable: the stall watch
        then ends the scan as before).
        """
        at = (progress.k, progress.j)
        if progress.done or not self.hold.update(at, rows):
            return None
        self.hold.reset()
        if at == self._failed_at:
            # Held again where a search found nothing: the robot has been held there since,
            # the same search would find nothing again (the stall watch ends the scan).
            return None
        # Held again at the desired point a reconfiguration put the lens on (the true robot is
        # not the model the plan was made on): no second plan to it, the next points only.
        return self.reach(step, progress, q_cmd, m, reason_of, passed=int(at == self._placed_at))

    def reach(
        self,
        step: int,
        progress: SubPointProgress,
        q_cmd: FloatArray,
        m: FloatArray,
        reason_of: Callable[[int], str],
        passed: int = 0,
    ) -> Reconfiguration | None:
        """Plan to the first reachable of the desired point and the next points; start playing.

        ``passed``: 1 to leave the desired point itself out (it is then skipped if a later point
        is reached).

        The points passed over are skipped with ``reason_of(k)`` (outside the rectangle in the
        current image) or, if that is '', :data:`REASON_UNREACHABLE`. None if none is reachable
        (nothing skipped, nothing played); the points up to the lookahead are then not tried
        again from :meth:`reach_outside`. None too while a search in a worker runs
        (:attr:`planning`): :meth:`poll` then gives its answer.
        """
        k, path = progress.k, self.scenario.path_axis_mm
        last = min(len(path) - 1, k + self.lookahead)
        at = [(k, progress.fraction)] + [
            (i, 1.0 / int(progress.parts[i])) for i in range(k + 1, last + 1)
        ]
        q_cmd = np.asarray(q_cmd, dtype=float)
        candidates = [self._target_mm(i, fraction, q_cmd, m) for i, fraction in at[passed:]]
        ctrl = self.scenario.controller
        limits = ctrl.limits
        # Images mode: planned from the registered q (the model's lens where the images put it),
        # played as commands with the command's offset to it (backlash, lengths) kept.
        q_from = self.sensing.model(q_cmd).q if self.images and self.sensing else q_cmd
        q_from = np.asarray(q_from, dtype=float)
        margins = (IMAGES_MARGIN_PX, IMAGES_TARGET_MARGIN_PX) if self.images else (0.0, 2.0)
        self.planner.submit({
            "model": self.scenario.model, "q_now": q_from, "q_initial": self.scenario.q_initial,
            "candidates_mm": candidates, "m": m, "lift_mm": self.lift_mm,
            "rect_px": ctrl.visibility_rect_px, "q_min": limits.q_min, "q_max": limits.q_max,
            "dq_max": limits.dq_max, "margin_px": margins[0], "target_margin_px": margins[1],
            "max_iterations": self.max_iterations,
        })  # fmt: skip
        self._pending = _Pending(step, k, progress.j, passed, last, q_cmd.copy(), q_cmd - q_from)
        return self.poll(progress, reason_of)

    def poll(
        self, progress: SubPointProgress, reason_of: Callable[[int], str]
    ) -> Reconfiguration | None:
        """The search's answer, if it has come: its plan started, or its points marked tried.

        With a plan, the points it passes over are skipped and its steps are played; with none,
        the points up to the lookahead are not tried again. None while the search runs, or if it
        found nothing.
        """
        pending = self._pending
        if pending is None:
            return None
        ready, found = self.planner.poll()
        if not ready:
            return None
        self._pending = None
        if found is None:
            self._tried_until = pending.last
            self._failed_at = (pending.k_held, pending.j_held)
            return None
        index, plan = found
        for _ in range(index + pending.passed):
            progress.skip(reason_of(progress.k) or REASON_UNREACHABLE)
        limits = self.scenario.controller.limits
        self._steps = [
            np.clip(q + pending.offset, limits.q_min, limits.q_max) for q in plan.q_steps
        ]
        self._placed_at = (progress.k, progress.j)
        q_cmd = pending.q_cmd
        self.records.append(
            ReconfigureRecord(
                step=pending.step,
                k_held=pending.k_held,
                k_target=progress.k,
                steps=len(plan.q_steps),
                plan_ms=plan.plan_time_s * 1e3,
                camera_move_mm=float(np.linalg.norm(plan.q_target[3:] - q_cmd[3:])),
                alpha_move_rad=float(plan.q_target[0] - q_cmd[0]),
            )
        )
        return plan

    def _target_mm(self, k: int, fraction: float, q_cmd: FloatArray, m: FloatArray) -> FloatArray:
        """The desired sub-point (F_c0) a reconfiguration puts the lens on.

        Model mode: the path's point. Images mode: where the image puts it, the ray through the
        desired pixel (the board's, as Algorithm 1 tracks it) in the current camera, on the
        plane through the path's point with normal m, carried to F_c0 by the commanded camera
        (the model's F_c0 is off the twin's by J_c's error times the camera's travel).
        """
        path = self.scenario.path_axis_mm
        point = desired_point(path, k, fraction)
        if not self.images or self.sensing is None:
            return point
        px = self.sensing.desired_px(k)
        if fraction < 1.0 and k > 0:
            pair = np.array([self.sensing.desired_px(k - 1), px])
            px = desired_point(pair, 1, fraction)
        camera = np.array([q_cmd[3], q_cmd[4], 0.0])
        ray = self.scenario.camera.ray(px)
        along = float(m @ ray)
        if abs(along) < 1e-6:
            return point
        return camera + ray * float(m @ (point - camera)) / along

    def reach_outside(
        self,
        step: int,
        progress: SubPointProgress,
        q_cmd: FloatArray,
        m: FloatArray,
        reason_of: Callable[[int], str],
    ) -> bool:
        """The desired point is outside the rectangle in the current image: reach it instead.

        :meth:`reach` it (or a later point) rather than skip it, unless a plan from here failed
        already.
        """
        if self.planning:
            return True
        if progress.k <= self._tried_until:
            return False
        return self.reach(step, progress, q_cmd, m, reason_of) is not None or self.planning
