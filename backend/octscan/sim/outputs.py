"""Files a scan writes with ``--out``: metrics.json, timeline.csv and the figures."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from octscan.scan.result import TIMELINE_COLUMNS, ScanResult


def write_timeline_csv(result: ScanResult, path: Path) -> None:
    """One row per step, the columns of :data:`~octscan.scan.result.TIMELINE_COLUMNS`."""
    rows = zip(*(result.timeline[c] for c in TIMELINE_COLUMNS), strict=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(TIMELINE_COLUMNS)
        for row in rows:
            writer.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in row])


def write_json(data: Any, path: Path) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def write_scan_outputs(result: ScanResult, metrics: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write everything of one scan into ``out_dir`` (created if needed)."""
    from octscan.sim.figures import write_figures

    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(metrics, out_dir / "metrics.json")
    write_timeline_csv(result, out_dir / "timeline.csv")
    written = [out_dir / "metrics.json", out_dir / "timeline.csv"]
    written += write_figures(result, out_dir)
    return written
