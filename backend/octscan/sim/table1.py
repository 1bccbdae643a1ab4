"""Table I of the paper: tracking errors under a random disturbance of m in a cone of aperture psi.

Each row runs the circle scan for several seeds and averages, over the seeds, each run's mean and
maximum error over its tracking steps. The rows can be taken for several tissues (``sim.tissue``:
rigid, penetrable, compliant); each row names its tissue. Beside the errors, the smoothness of the
motion: per joint travel / net and the share of steps at the step bound (issue 16).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from octscan.config import Config
from octscan.scan.metrics import scan_metrics
from octscan.scan.scenario import build_scenario
from octscan.sim.runner import run_scan

PSI_DEG = (0.0, 33.0, 62.0, 84.0)

PAPER_TABLE1: dict[float, dict[str, float]] = {
    0.0: {"orientation_err_mean": 0.00, "orientation_err_max": 0.01, "image_err_px_mean": 0.70,
          "image_err_px_max": 2.97, "depth_err_mm_mean": 0.09, "depth_err_mm_max": 0.24,
          "err3d_mm_mean": 0.18, "err3d_mm_max": 0.47},
    33.0: {"orientation_err_mean": 0.06, "orientation_err_max": 0.22, "image_err_px_mean": 0.98,
           "image_err_px_max": 2.82, "depth_err_mm_mean": 0.10, "depth_err_mm_max": 0.55,
           "err3d_mm_mean": 0.22, "err3d_mm_max": 0.58},
    62.0: {"orientation_err_mean": 0.08, "orientation_err_max": 0.29, "image_err_px_mean": 1.08,
           "image_err_px_max": 3.36, "depth_err_mm_mean": 0.18, "depth_err_mm_max": 1.00,
           "err3d_mm_mean": 0.30, "err3d_mm_max": 1.22},
    84.0: {"orientation_err_mean": 0.14, "orientation_err_max": 0.47, "image_err_px_mean": 1.26,
           "image_err_px_max": 4.85, "depth_err_mm_mean": 0.48, "depth_err_mm_max": 2.62,
           "err3d_mm_mean": 0.58, "err3d_mm_max": 2.66},
}  # fmt: skip
"""Table I of the paper: average (max) over the tracking steps."""

ERROR_COLUMNS = (
    ("orientation", "orientation_err"),
    ("image (px)", "image_err_px"),
    ("depth (mm)", "depth_err_mm"),
    ("3D (mm)", "err3d_mm"),
)


SMOOTHNESS_JOINTS = ("alpha", "beta", "d", "q_x", "q_y")
"""The joints of the smoothness table (scan.metrics.JOINTS)."""


def table1_rows(base: Config, seeds: int, tissue: str | None = None) -> list[dict[str, Any]]:
    """One row per psi: seed averages of every numeric metric of ``sim run``.

    ``tissue``: the ``sim.tissue`` to run (default: the config's). Each row also carries the
    worst seed's d travel / net (``d_travel_net_ratio_max``). As in the paper, every tracking
    step aims at the next desired point (``path.bscan_spacing_mm`` is set to
    ``path.spacing_mm``: no sub-points, :mod:`octscan.control.sub_points`).
    """
    tissue = base.sim.tissue if tissue is None else tissue
    rows: list[dict[str, Any]] = []
    # The paper's setup: one tracking step (one B-scan) per desired point, no sub-points.
    path = base.path.model_copy(update={"bscan_spacing_mm": base.path.spacing_mm})
    for psi in PSI_DEG:
        runs = []
        for seed in range(seeds):
            sim = base.sim.model_copy(
                update={"normal_noise_cone_deg": psi, "seed": seed, "tissue": tissue}
            )
            cfg = base.model_copy(update={"sim": sim, "path": path})
            runs.append(scan_metrics(run_scan(build_scenario(cfg))))
        row: dict[str, Any] = {"psi_deg": psi, "seeds": seeds, "tissue": tissue}
        for key, value in runs[0].items():
            if isinstance(value, (bool, str)) or key in ("seed", "normal_noise_cone_deg"):
                continue
            if isinstance(value, (int, float)):
                row[key] = float(np.mean([r[key] for r in runs]))
        row["d_travel_net_ratio_max"] = float(np.max([r["d_travel_net_ratio"] for r in runs]))
        row["done_all"] = all(r["done"] for r in runs)
        rows.append(row)
    return rows


def table1_markdown(rows: list[dict[str, Any]]) -> str:
    """The table as Markdown: ours beside the paper's, 'average (max)' as in Table I."""
    head = (
        "| psi (deg) | "
        + " | ".join(f"{name} ours | {name} paper" for name, _ in ERROR_COLUMNS)
        + " |"
    )
    sep = "|" + "---|" * (1 + 2 * len(ERROR_COLUMNS))
    lines = [head, sep]
    for row in rows:
        paper = PAPER_TABLE1.get(row["psi_deg"], {})
        cells = [f"{row['psi_deg']:g}"]
        for _, key in ERROR_COLUMNS:
            cells.append(f"{row[key + '_mean']:.2f} ({row[key + '_max']:.2f})")
            if paper:
                cells.append(f"{paper[key + '_mean']:.2f} ({paper[key + '_max']:.2f})")
            else:
                cells.append("-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def smoothness_markdown(rows: list[dict[str, Any]]) -> str:
    """Per joint travel / net and share of steps at the step bound, seed means, and contact."""
    head = (
        "| psi (deg) | "
        + " | ".join(f"{j} travel/net (at bound)" for j in SMOOTHNESS_JOINTS)
        + " | d travel/net worst seed | contact_ratio |"
    )
    sep = "|" + "---|" * (3 + len(SMOOTHNESS_JOINTS))
    lines = [head, sep]
    for row in rows:
        cells = [f"{row['psi_deg']:g}"]
        for j in SMOOTHNESS_JOINTS:
            cells.append(
                f"{row[j + '_travel_net_ratio']:.2f} ({row[j + '_at_step_bound_share']:.2f})"
            )
        cells.append(f"{row['d_travel_net_ratio_max']:.2f}")
        cells.append(f"{row['contact_ratio']:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tissues_markdown(rows: list[dict[str, Any]]) -> str:
    """The error table and the smoothness table, one pair per tissue of ``rows``."""
    parts: list[str] = []
    tissues = list(dict.fromkeys(str(row["tissue"]) for row in rows))
    for tissue in tissues:
        mine = [row for row in rows if row["tissue"] == tissue]
        parts.append(f"tissue: {tissue}\n\n{table1_markdown(mine)}\n\n{smoothness_markdown(mine)}")
    return "\n\n".join(parts)
