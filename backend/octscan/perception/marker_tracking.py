"""Kalman filtering of the markers' image positions (Section VI-A).

One filter per marker (filterpy's ``KalmanFilter``), state x = [u, v] [px]. The prediction is
driven by the model: the control input is the image displacement that the kinematic model
predicts for the step's commanded Delta q_ins, so

    x_k|k-1 = x_k-1 + B u_k,  B = I,  u_k = pi(t_i(q_ins + Delta q_ins)) - pi(t_i(q_ins))
    P_k|k-1 = P_k-1 + Q                                   (Q: model error per step, backlash)

and a detection z_k of the marker in a new frame updates it

    K = P H' (H P H' + R)^-1,  x = x + K (z - H x),  P = (I - K H) P,   H = I.

When the marker is lost (occlusion, glint, out of the window) or a frame has not arrived, the
update is skipped: the estimate is the model's alone, as the paper prescribes ("the update step is
only based on the analytical model"), and its covariance grows by Q per step until the marker is
seen again. A detection farther from the prediction than ``gate_sigmas`` standard deviations is
refused (a blob that is not the marker). The camera translation does not move the markers in the
image: the channel is fixed in F_ck, so only Delta q_ins enters u_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from octscan.perception.markers import N_MARKERS, MarkerDetections
from octscan.types import FloatArray


@dataclass(frozen=True)
class TrackerSettings:
    """Noise of the filters; ``perception.markers`` in configs/default.yaml."""

    detection_sigma_px: float = 1.0
    process_sigma_px: float = 2.0
    gate_sigmas: float = 6.0
    initial_sigma_px: float = 20.0
    """Uncertainty of the model's first guess, before the first detection."""

    def __post_init__(self) -> None:
        for name in ("detection_sigma_px", "process_sigma_px", "gate_sigmas", "initial_sigma_px"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class TrackedMarkers:
    """The filtered marker positions after one step."""

    uv_px: FloatArray
    """(2, 2): row i = estimated image position of marker i [px] (p_reg of eq. 21)."""
    sigma_px: FloatArray
    """(2,): standard deviation of each estimate (sqrt of the mean of P's diagonal) [px]."""
    updated: np.ndarray
    """(2,) bool: whether marker i was corrected by a detection this step."""
    frames_lost: np.ndarray
    """(2,) int: consecutive frames in which marker i was not detected (0 when seen)."""


class MarkerTracker:
    """The two markers' Kalman filters."""

    def __init__(self, initial_uv_px: FloatArray, settings: TrackerSettings) -> None:
        initial = np.asarray(initial_uv_px, dtype=float).reshape(N_MARKERS, 2)
        if not np.all(np.isfinite(initial)):
            raise ValueError("the markers' initial image positions must be finite")
        self.settings = settings
        self.filters: list[KalmanFilter] = []
        for i in range(N_MARKERS):
            kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)
            kf.x = initial[i].reshape(2, 1).copy()
            kf.F = np.eye(2)
            kf.B = np.eye(2)
            kf.H = np.eye(2)
            kf.P = np.eye(2) * settings.initial_sigma_px**2
            kf.Q = np.eye(2) * settings.process_sigma_px**2
            kf.R = np.eye(2) * settings.detection_sigma_px**2
            self.filters.append(kf)
        self.frames_lost = np.zeros(N_MARKERS, dtype=np.int64)
        self.refused = 0
        """Detections refused by the gate so far."""

    def uv_px(self) -> FloatArray:
        """(2, 2) current estimates."""
        return np.array([kf.x[:, 0] for kf in self.filters])

    def predict(self, model_displacement_px: FloatArray) -> FloatArray:
        """Time update with the model's image displacement of each marker (2, 2); returns x."""
        du = np.asarray(model_displacement_px, dtype=float).reshape(N_MARKERS, 2)
        for kf, u in zip(self.filters, du, strict=True):
            if not np.all(np.isfinite(u)):
                u = np.zeros(2)  # a marker the model cannot project: hold it
            kf.predict(u=u.reshape(2, 1))  # x = F x + B u ; P = F P F' + Q
        return self.uv_px()

    def update(self, detections: MarkerDetections | None) -> np.ndarray:
        """Measurement update with a new frame's detections (None: no new frame this step).

        Returns (2,) bool: which markers a detection corrected.
        """
        updated = np.zeros(N_MARKERS, dtype=bool)
        if detections is None:
            return updated
        gate2 = self.settings.gate_sigmas**2
        for i, kf in enumerate(self.filters):
            z = detections.uv_px[i]
            if not np.all(np.isfinite(z)):
                self.frames_lost[i] += 1
                continue
            y = z.reshape(2, 1) - kf.H @ kf.x  # innovation
            S = kf.H @ kf.P @ kf.H.T + kf.R
            if float((y.T @ np.linalg.solve(S, y)).item()) > gate2:
                self.refused += 1
                self.frames_lost[i] += 1
                continue
            kf.update(z.reshape(2, 1))
            self.frames_lost[i] = 0
            updated[i] = True
        return updated

    def state(self, updated: np.ndarray) -> TrackedMarkers:
        sigma = np.array([np.sqrt(np.trace(kf.P) / 2.0) for kf in self.filters])
        return TrackedMarkers(self.uv_px(), sigma, updated.copy(), self.frames_lost.copy())
