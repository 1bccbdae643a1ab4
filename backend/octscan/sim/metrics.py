"""The scan metrics of ``octscan sim run`` (errors as Section V defines them).

Errors are taken over the tracking steps, each measured after the step's motion against the
desired point that step aimed at, on the ground truth:
orientation |n^T m|, image ||p_i - p_i,d|| [px] (in the current camera image), depth
|m^T (t - t_d)| [mm], 3D ||t - t_d|| [mm].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from octscan.control.contact_state import ContactState
from octscan.sim.runner import ScanResult, tracking_mask

ERROR_KEYS = ("orientation_err", "image_err_px", "depth_err_mm", "err3d_mm")


def _stat(values: np.ndarray, fn: Any) -> float:
    return float(fn(values)) if values.size else float("nan")


def scan_metrics(result: ScanResult) -> dict[str, Any]:
    """The metrics dict (the JSON object ``sim run`` prints last)."""
    sc = result.scenario
    cfg = sc.config
    track = tracking_mask(result)
    out: dict[str, Any] = {
        "steps": int(len(result.timeline["step"])),
        "tracking_steps": int(track.sum()),
    }
    for key in ERROR_KEYS:
        v = result.column(key)[track]
        out[f"{key}_mean"] = _stat(v, np.mean)
        out[f"{key}_max"] = _stat(v, np.max)
    contact = result.column("contact_state") == int(ContactState.CONTACT)
    out["contact_ratio"] = float(contact[track].mean()) if track.any() else 0.0
    # A path point counts as covered if a step aimed at it ended within the thresholds, in contact.
    thr = sc.thresholds
    ok = (
        contact
        & (result.column("orientation_err") < thr.orientation)
        & (result.column("image_err_px") < thr.image_px)
    )
    reached = np.zeros(len(sc.path_axis_mm), dtype=bool)
    reached[result.column("k")[ok].astype(int)] = True
    out["path_coverage"] = float(reached.mean())
    step_ms = result.column("step_ms")
    solve_us = result.column("solve_ms") * 1e3
    out["step_ms_p50"] = _stat(step_ms, np.median)
    out["step_ms_p99"] = _stat(step_ms, lambda v: np.percentile(v, 99))
    out["solve_us_p50"] = _stat(solve_us, np.median)
    out["solve_us_p99"] = _stat(solve_us, lambda v: np.percentile(v, 99))
    out["path_points"] = int(len(sc.path_axis_mm))
    out["done"] = bool(result.done)
    out["stopped_by"] = result.stopped_by
    out["solver_osqp"] = result.counts.osqp
    out["solver_exact_fallback"] = result.counts.exact_fallback
    out["solver_held"] = result.counts.held
    q, dq = result.q(), result.dq()
    lim = sc.controller.limits
    out["joint_limit_violations"] = int(
        np.sum(np.any((q < lim.q_min - 1e-12) | (q > lim.q_max + 1e-12), axis=1))
        + np.sum(np.any(np.abs(dq) > lim.dq_max + 1e-12, axis=1))
    )
    u0, v0, u1, v1 = sc.controller.visibility_rect_px
    u, v = result.column("s_u_px"), result.column("s_v_px")
    outside = np.maximum.reduce([u0 - u, u - u1, v0 - v, v - v1, np.zeros_like(u)])
    out["visibility_excursion_px_max"] = _stat(outside, np.max) if outside.size else 0.0
    cam = np.hypot(result.column("true_qx_mm"), result.column("true_qy_mm"))
    out["camera_travel_mm_max"] = _stat(cam, np.max)
    out["transport"] = cfg.sim.transport
    out["wall_time_s"] = result.wall_time_s
    out["simulated_time_s"] = len(result.timeline["step"]) * cfg.twin.control_period_s
    """The scan's duration at the control rate (one step per twin.control_period_s)."""
    out["seed"] = cfg.sim.seed
    out["normal_noise_cone_deg"] = cfg.sim.normal_noise_cone_deg
    return out
