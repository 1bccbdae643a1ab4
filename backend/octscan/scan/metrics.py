"""The scan metrics of ``octscan sim run`` (errors as Section V defines them).

Errors are taken over the tracking steps, each measured after the step's motion against the
desired point that step aimed at, on the ground truth:
orientation |n^T m|, image ||p_i - p_i,d|| [px] (in the current camera image), depth
|m^T (t - t_d)| [mm], 3D ||t - t_d|| [mm].
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from octscan.control.contact_state import ContactState
from octscan.scan.bscan_spacing import bscan_spacing_metrics
from octscan.scan.edge_reconfigure import MODE_RECONFIGURE
from octscan.scan.result import PERCEPTION_COLUMNS, ScanResult, tracking_mask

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
    # ...at the point itself, not at a sub-point short of it (control/sub_points.py).
    ok &= result.column("at_point").astype(bool)
    # ...by Algorithm 1, not by the descent of a lift-and-reconfigure (scan/edge_reconfigure.py).
    ok &= result.column("mode") != MODE_RECONFIGURE
    reached = np.zeros(len(sc.path_axis_mm), dtype=bool)
    reached[result.column("k")[ok].astype(int)] = True
    out["path_coverage"] = float(reached.mean())
    out.update(skip_metrics(result, reached))
    out.update(tracking_bscan_spacing(result, track))
    # The QP steps' times (a reconfiguration's steps, which solve no QP, are NaN).
    step_ms = _finite(result.column("step_ms"))
    solve_us = _finite(result.column("solve_ms")) * 1e3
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
    out.update(smoothness_metrics(q, dq, sc.q_initial, lim.dq_max))
    out.update(reconfigure_metrics(result))
    out["transport"] = cfg.sim.transport
    out["wall_time_s"] = result.wall_time_s
    out["simulated_time_s"] = len(result.timeline["step"]) * cfg.twin.control_period_s
    """The scan's duration at the control rate (one step per twin.control_period_s)."""
    out["seed"] = cfg.sim.seed
    out["normal_noise_cone_deg"] = cfg.sim.normal_noise_cone_deg
    out.update(perception_metrics(result))
    return out


def _finite(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def reconfigure_metrics(result: ScanResult) -> dict[str, Any]:
    """The lift-and-reconfigures of the scan (``control.visibility_reconfigure``).

    How many, their steps, the longest plan [ms] and each one (at which step, from which point
    to which).
    """
    records = result.reconfigurations
    return {
        "reconfigurations": len(records),
        "reconfigure_steps": int(np.sum(result.column("mode") == MODE_RECONFIGURE)),
        "reconfigure_plan_ms_max": max((r.plan_ms for r in records), default=0.0),
        "reconfigure_records": [asdict(r) for r in records],
    }


def skip_metrics(result: ScanResult, reached: np.ndarray) -> dict[str, Any]:
    """The points skipped (outside the visibility rectangle), why, and the coverage of the rest.

    ``path_coverage_inside``: the share of the points not skipped that were reached (as
    ``path_coverage``); ``skipped_stretches``: consecutive skipped points with one reason.
    """
    skipped = result.skipped
    inside = np.ones(len(reached), dtype=bool)
    inside[list(skipped)] = False
    reasons: dict[str, int] = {}
    stretches: list[dict[str, Any]] = []
    for k in sorted(skipped):
        why = skipped[k]
        reasons[why] = reasons.get(why, 0) + 1
        last = stretches[-1] if stretches else None
        if last is not None and last["last"] == k - 1 and last["reason"] == why:
            last["last"] = k
        else:
            stretches.append({"first": k, "last": k, "reason": why})
    return {
        "points_skipped": len(skipped),
        "skipped_reasons": reasons,
        "skipped_stretches": stretches,
        "path_coverage_inside": float(reached[inside].mean()) if inside.any() else float("nan"),
    }


def tracking_bscan_spacing(result: ScanResult, track: np.ndarray) -> dict[str, Any]:
    """The tracking B-scans' spacing on the tissue and the image columns they measure.

    One B-scan per tracking step at the lens position after its motion; a step that saw no
    tissue (state I) gives no image column (:mod:`octscan.scan.bscan_spacing`).
    """
    sc = result.scenario
    t = np.column_stack([result.column(c) for c in ("t_x_mm", "t_y_mm", "t_z_mm")])
    t = t.reshape(-1, 3)[track]
    path = sc.path_axis_mm
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    hint = arc[result.column("k")[track].astype(int)] if t.size else np.zeros(0)
    tissue = result.column("contact_state")[track] != int(ContactState.NO_OBJECT)
    out = bscan_spacing_metrics(t, hint, path, sc.plane.m, sc.config.path.bscan_spacing_mm)
    columns = bscan_spacing_metrics(
        t[tissue], hint[tissue], path, sc.plane.m, sc.config.path.bscan_spacing_mm
    )
    out.update({k: v for k, v in columns.items() if k.startswith("bscan_columns_")})
    return out


JOINTS = (("alpha", "rad"), ("beta", "rad"), ("d", "mm"), ("q_x", "mm"), ("q_y", "mm"))
"""The joints of q as the smoothness metrics name them, with their units."""
AT_BOUND_RATIO = 1.0 - 1e-3
"""|Delta q_j| at or above this share of its step bound counts as at the bound."""


def smoothness_metrics(
    q: np.ndarray, dq: np.ndarray, q_initial: np.ndarray, dq_max: np.ndarray
) -> dict[str, float]:
    """Per joint over all steps: travel, net motion, their ratio and the share at the step bound.

    Travel is sum |Delta q_j|, net |q_j,end - q_j,initial|; the ratio is 1 for a motion that
    never turns back (NaN without net motion). A bang-bang joint sits at its step bound.
    """
    out: dict[str, float] = {}
    for j, (name, unit) in enumerate(JOINTS):
        step = np.abs(dq[:, j]) if dq.size else np.zeros(0)
        travel = float(step.sum())
        net = float(abs(q[-1, j] - q_initial[j])) if q.size else 0.0
        out[f"{name}_travel_{unit}"] = travel
        out[f"{name}_net_{unit}"] = net
        out[f"{name}_travel_net_ratio"] = travel / net if net > 1e-9 else float("nan")
        out[f"{name}_at_step_bound_share"] = (
            float(np.mean(step >= AT_BOUND_RATIO * dq_max[j])) if step.size else 0.0
        )
    return out


CONTACT_NAMES = {int(s): s.name.lower() for s in ContactState}


def _finite_stat(values: np.ndarray, fn: Any) -> float | None:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else None


def perception_metrics(result: ScanResult) -> dict[str, Any]:
    """Perception against the twin's ground truth over all steps (Section VI; null in model mode).

    Marker errors are the filtered positions against the true projections of the markers'
    centres; the probe's position and direction are the registered model's against the true
    lens, in the camera frame F_ck; the contact confusion counts, for every step, the true state
    (rows) against the detected one (columns).
    """
    cfg = result.scenario.config
    out: dict[str, Any] = {"perception_mode": cfg.perception.mode}
    images = cfg.perception.mode == "images"
    col = {c: result.column(c).astype(float) for c in PERCEPTION_COLUMNS}
    p99 = lambda v: np.percentile(v, 99)  # noqa: E731
    markers = np.concatenate([col["marker0_err_px"], col["marker1_err_px"]])
    stats: list[tuple[str, np.ndarray, Any]] = [
        ("marker_err_px_mean", markers, np.mean),
        ("marker_err_px_max", markers, np.max),
        ("marker0_err_px_mean", col["marker0_err_px"], np.mean),
        ("marker0_err_px_max", col["marker0_err_px"], np.max),
        ("probe_position_err_mm_mean", col["probe_position_err_mm"], np.mean),
        ("probe_position_err_mm_max", col["probe_position_err_mm"], np.max),
        ("probe_direction_err_deg_mean", col["probe_direction_err_deg"], np.mean),
        ("probe_direction_err_deg_max", col["probe_direction_err_deg"], np.max),
        ("normal_err_deg_median", col["normal_err_deg"], np.median),
        ("normal_err_deg_max", col["normal_err_deg"], np.max),
        ("path_err_px_mean", col["path_err_px"], np.mean),
        ("path_err_px_max", col["path_err_px"], np.max),
        ("perception_ms_p50", col["perception_ms"], np.median),
        ("perception_ms_p99", col["perception_ms"], p99),
        ("board_ms_p50", col["board_ms"], np.median),
        ("board_ms_p99", col["board_ms"], p99),
    ]
    for key, values, fn in stats:
        out[key] = _finite_stat(values, fn) if images else None
    truth = result.column("contact_state").astype(int)
    detected = result.column("contact_detected").astype(int)
    if images and truth.size:
        out["contact_accuracy"] = float(np.mean(truth == detected))
        out["contact_confusion"] = {
            CONTACT_NAMES[t]: {
                CONTACT_NAMES[d]: int(np.sum((truth == t) & (detected == d))) for d in CONTACT_NAMES
            }  # fmt: skip
            for t in CONTACT_NAMES
        }
    else:
        out["contact_accuracy"] = None
        out["contact_confusion"] = None
    return out
