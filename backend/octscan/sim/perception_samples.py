"""``octscan perception samples``: pictures of perception in the middle of a scan (Fig. 5).

An images-mode circle scan on the in-process twin; at one step the newest endoscope frame and
B-scan are drawn with what perception made of them (:mod:`octscan.perception.overlay`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from octscan.config import load_config
from octscan.perception.estimator import decode_bscan, decode_frame
from octscan.perception.overlay import draw_bscan_panel, draw_endoscope_overlay
from octscan.scan.image_sensing import ImageSensing
from octscan.scan.scenario import build_scenario
from octscan.scan.sensing import Sensed
from octscan.sim.runner import make_sensor_plant, run_scan
from octscan.types import FloatArray


class _Snapshot(ImageSensing):
    """ImageSensing that draws its observations at step ``at``."""

    def __init__(self, *args: object, at: int, **kwargs: object) -> None:
        self.at = at
        self.calls = 0
        self.pictures: dict[str, np.ndarray] = {}
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def sense(self, q_cmd: FloatArray, dq: FloatArray) -> Sensed:
        sensed = super().sense(q_cmd, dq)
        self.calls += 1
        if self.calls == self.at:
            self._draw()
        return sensed

    def _draw(self) -> None:
        e = self.estimate
        truth = self.plant.ground_truth()
        k = int(np.argmin(np.linalg.norm(e.path_px - e.probe.s_ck_px, axis=1)))
        self.pictures["perception_endoscope"] = draw_endoscope_overlay(
            decode_frame(self.last_frame),
            e,
            self.scenario.camera,
            k,
            detections=self.estimator.last_detections,
            board=self.estimator.board_now(e.probe.q),
            true_markers_px=None if truth is None else np.asarray(truth.marker_uv_px),
        )
        scan, settings = self.last_bscan, self.estimator.contact_settings
        if scan is not None and settings is not None:
            from octscan.perception.oct_contact import detect_contact

            polar = decode_bscan(scan)
            self.pictures["perception_bscan"] = draw_bscan_panel(
                polar, detect_contact(polar, settings), settings
            )


def write_perception_samples(out_dir: Path, at_step: int = 120) -> list[Path]:
    """Scan the circle through the twin's images and write the pictures of step ``at_step``."""
    # The scan runs up to the pictures' step only (its step budget), not to the path's end.
    budget = max(1, at_step)
    scenario = build_scenario(
        load_config(None, ["perception.mode=images", f"control.max_steps={budget}"])
    )
    sensing = _Snapshot(scenario, make_sensor_plant(scenario), at=at_step)
    try:
        run_scan(scenario, sensing=sensing)
    finally:
        sensing.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, image in sensing.pictures.items():
        path = out_dir / f"{name}.png"
        cv2.imwrite(str(path), image)
        written.append(path)
    return written
