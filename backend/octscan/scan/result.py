"""A scan's record: its per-step timeline, the columns it has, and how its QPs were solved.

Every consumer of a scan reads this: the metrics (:mod:`octscan.scan.metrics`), ``sim run``'s
files and figures, the service's reports and recordings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from octscan.control.algorithm1 import Mode
from octscan.control.verified_solver import SolveCounts
from octscan.scan.scenario import Scenario
from octscan.types import FloatArray

TIMELINE_COLUMNS = (
    "step", "mode", "k", "at_point", "contact_state", "eta_mm",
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
    skipped: dict[int, str] = field(default_factory=dict)
    """The path points skipped, by index, with why (outside the visibility rectangle)."""
    problems: list[object] = field(default_factory=list)
    """The QPs of the scan, when ``keep_problems`` was asked (for solver tests)."""
    stopped_by: str = ""
    """Why the scan stopped before its path was done ('' if it did not): a step that could not
    be solved, a stall (``control.stall_timeout_s``) or the step budget (``control.max_steps``),
    with what held it back."""
    reconfigurations: list[Any] = field(default_factory=list)
    """The lift-and-reconfigures played (scan/edge_reconfigure.py's ReconfigureRecord)."""
    stalled: bool = False
    """The path not done, the robot fine: stalled at a point, or the step budget spent."""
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


def tracking_mask(result: ScanResult) -> np.ndarray:
    """Boolean mask of the tracking steps."""
    return result.column("mode") == Mode.TRACKING.value
