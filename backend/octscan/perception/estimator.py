"""The controller's observations from images (Algorithm 1, lines 3-6).

These are Fig. 3's pose estimation and contact detection modules.

:class:`ImageEstimator` turns the bridge's messages into what the QP needs, each step:

- **control path** (every step, timed): the markers in the newest endoscope frame
  (:mod:`~octscan.perception.markers`), their Kalman filters driven by the model
  (:mod:`~octscan.perception.marker_tracking`), the registration QP (eqs. 21-22,
  :mod:`~octscan.perception.registration`) giving q_ins and so n and p_i,k, and the contact state
  of the newest B-scan (:mod:`~octscan.perception.oct_contact`);
- **board** (each new frame, off the control path, timed apart): the ChArUco board's pose gives
  m (:mod:`~octscan.perception.board`) and carries the drawn path into the current frame
  (:mod:`~octscan.perception.path_update`). The latest good result is kept; a frame where the
  board is not found leaves m and the path as they were.

The camera's translation [q_x, q_y] in the configuration estimate is the commanded one (the
markers do not see it: the channel is fixed in F_ck); it only enters the Jacobians. The desired
point comes from the board, so a J_c error does not bias where the probe is sent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from octscan.bridge import messages as msg
from octscan.config import Config
from octscan.control.contact_state import ContactState
from octscan.errors import PerceptionError
from octscan.kinematics.robot import ProbeKinematics, RobotModel
from octscan.perception.board import BoardDetector, BoardObservation
from octscan.perception.board_worker import BoardWorker
from octscan.perception.marker_tracking import MarkerTracker, TrackedMarkers, TrackerSettings
from octscan.perception.markers import MarkerDetections, MarkerDetectorSettings, detect_markers
from octscan.perception.oct_contact import ContactDetection, ContactDetectorSettings, detect_contact
from octscan.perception.path_update import PlanePath
from octscan.perception.registration import Registrar, Registration, marker_sigmas_mm
from octscan.types import FloatArray


def decode_frame(frame: msg.EndoscopeFrame) -> np.ndarray:
    """The BGR image (H, W, 3) uint8 of an EndoscopeFrame message."""
    if frame.encoding == "bgr8":
        image = np.frombuffer(frame.data, dtype=np.uint8)
        if image.size != frame.width_px * frame.height_px * 3:
            raise PerceptionError(
                f"bgr8 frame of {image.size} bytes for {frame.width_px}x{frame.height_px}"
            )
        return image.reshape(frame.height_px, frame.width_px, 3)
    if frame.encoding in ("jpeg", "png"):
        decoded = cv2.imdecode(np.frombuffer(frame.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if decoded is None:
            raise PerceptionError(f"undecodable {frame.encoding} endoscope frame")
        return np.asarray(decoded)
    raise PerceptionError(f"unsupported endoscope frame encoding {frame.encoding!r}")


def decode_bscan(scan: msg.BScan) -> np.ndarray:
    """The polar image (depth_samples, a_lines) uint8 of a BScan message."""
    if scan.encoding == "mono8":
        image = np.frombuffer(scan.data, dtype=np.uint8)
        if image.size != scan.depth_samples * scan.a_lines:
            raise PerceptionError(
                f"mono8 B-scan of {image.size} bytes for {scan.depth_samples}x{scan.a_lines}"
            )
        return image.reshape(scan.depth_samples, scan.a_lines)
    if scan.encoding == "png":
        decoded = cv2.imdecode(np.frombuffer(scan.data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
        if decoded is None:
            raise PerceptionError("undecodable png B-scan")
        return np.asarray(decoded)
    raise PerceptionError(f"unsupported B-scan encoding {scan.encoding!r}")


@dataclass(frozen=True)
class StepEstimate:
    """What perception gives the controller at one step."""

    q_ins: FloatArray
    """Registered [alpha_rad, beta_rad, d_mm] (3,)."""
    probe: ProbeKinematics
    """The model at [q_ins, commanded q_x, q_y]: n, p_i,k (s_ck_px) and the Jacobians."""
    markers: TrackedMarkers
    registration: Registration
    contact: ContactState
    contact_detection: ContactDetection | None
    """Of this step's B-scan (None: none arrived, the last state is kept)."""
    m: FloatArray
    """The tissue normal from the board (3,), F_ck = F_c0 orientation."""
    path_px: FloatArray
    """(K, 2) the drawn path in the current image."""
    board: BoardObservation | None
    """The board result this step took (None: none new)."""
    control_path_s: float
    """Wall time of markers + filter + registration + B-scan this step."""
    board_s: float
    """Wall time of the board detection whose result this step took (0 with none: no new
    frame inline, no new result from the worker)."""
    new_frame: bool


@dataclass
class _Latest:
    """The estimator's state between steps."""

    board: BoardObservation
    """The last good board pose, at its frame's exposure."""
    board_camera_mm: FloatArray
    """The camera's translation (the motors' q_x, q_y) when that frame was exposed (3,)."""
    contact: ContactState = ContactState.NO_OBJECT
    q_ins: FloatArray = field(default_factory=lambda: np.zeros(3))
    encoder_offset: FloatArray = field(default_factory=lambda: np.zeros(3))
    """q_ins as the markers show it minus the encoders' q_ins, averaged over the frames where
    both markers are seen: backlash and the model's length errors, carried while one is lost."""


OFFSET_GAIN = 0.3
"""Weight of a new observation in the running encoder offset (about 3 frames' memory)."""


def _camera_mm(q: FloatArray) -> FloatArray:
    """The camera's translation t_c0_ck of a configuration (eq. 3: E [q_x q_y])."""
    return np.array([q[3], q[4], 0.0])


def contact_settings(config: Config, scan: msg.BScan) -> ContactDetectorSettings:
    """The contact detector of ``perception.oct`` for the layout of this bridge's B-scans."""
    o = config.perception.oct
    # The config's keys are the detector's own field names (a test keeps them so).
    return ContactDetectorSettings.from_layout(
        scan.start_radius_mm,
        scan.depth_pixel_mm,
        config.robot.sheath_radius_mm,
        o.marker_thickness_mm,
        **o.model_dump(exclude={"marker_thickness_mm"}),
    )


def charuco_board(config: Config) -> cv2.aruco.CharucoBoard:
    """The board of ``perception.board`` as OpenCV describes it, lengths in mm."""
    b = config.perception.board
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, b.dictionary))
    return cv2.aruco.CharucoBoard((b.squares_x, b.squares_y), b.square_mm, b.marker_mm, dictionary)


class ImageEstimator:
    """Perception from the endoscope frames and B-scans of one scan."""

    def __init__(self, config: Config, model: RobotModel, q_min: FloatArray, q_max: FloatArray,
                 drawn_px: FloatArray) -> None:  # fmt: skip
        p = config.perception
        self.config = config
        self.model = model
        self.drawn_px = np.asarray(drawn_px, dtype=float)
        mk = p.markers
        self.detector_settings = MarkerDetectorSettings(
            hsv_ranges=tuple(
                ((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])) for lo, hi in mk.hsv_ranges
            ),
            min_pixels=mk.min_pixels,
            search_radius_px=mk.search_radius_px,
        )
        self.tracker_settings = TrackerSettings(
            detection_sigma_px=mk.detection_sigma_px,
            process_sigma_px=mk.process_sigma_px,
            gate_sigmas=mk.gate_sigmas,
        )
        self.registrar = Registrar(
            model,
            marker_sigmas_mm(model, np.array(mk.offsets_from_lens_mm)),
            np.asarray(q_min)[:3],
            np.asarray(q_max)[:3],
            iterations=p.registration.iterations,
            damping_px2=p.registration.damping_px2,
            prior_sigma=None
            if p.registration.prior_sigma is None
            else np.array(p.registration.prior_sigma),
        )
        self.board_detector = BoardDetector(charuco_board(config), model.camera)
        self.board_worker: BoardWorker | None = None
        """perception.board_worker: the board on its own thread (else inline, deterministic)."""
        self._board_index = 0
        self.tracker: MarkerTracker | None = None
        self.path: PlanePath | None = None
        self.contact_settings: ContactDetectorSettings | None = None
        self.last_contact: ContactDetection | None = None
        """The newest B-scan's contact detection."""
        self._latest: _Latest | None = None
        self.last_detections: MarkerDetections | None = None

    # -- pieces ---------------------------------------------------------------------------------
    def _contact(self, scan: msg.BScan | None) -> ContactDetection | None:
        if scan is None:
            return None
        if self.contact_settings is None:
            self.contact_settings = contact_settings(self.config, scan)
        self.last_contact = detect_contact(decode_bscan(scan), self.contact_settings)
        return self.last_contact

    def _board(
        self, image: np.ndarray | None, camera_at_frame_mm: FloatArray
    ) -> tuple[BoardObservation | None, float]:
        """The step's board: detected inline on a new frame, or the worker's newest result."""
        latest = self._latest
        if self.board_worker is not None:
            if image is not None:
                self.board_worker.submit(image, camera_at_frame_mm)
            result = self.board_worker.latest()
            if result is None or result.index <= self._board_index:
                return None, 0.0
            self._board_index = result.index
            if result.observation.ok and latest is not None:
                latest.board = result.observation
                latest.board_camera_mm = result.camera_mm
            return result.observation, result.duration_s
        if image is None:
            return None, 0.0
        t0 = time.perf_counter()
        obs = self.board_detector.detect(image)
        if obs.ok and latest is not None:
            latest.board = obs
            latest.board_camera_mm = camera_at_frame_mm
        return obs, time.perf_counter() - t0

    def board_now(self, q_now: FloatArray) -> BoardObservation:
        """The last good board pose, carried to now by the camera's motion since its exposure.

        R_c0_ck = I (Section III-A): in F_ck the board only translates.
        """
        latest = self._latest
        if latest is None:
            raise PerceptionError("ImageEstimator used before start")
        moved = _camera_mm(q_now) - latest.board_camera_mm
        return replace(latest.board, t_cam_board_mm=latest.board.t_cam_board_mm - moved)

    def close(self) -> None:
        """Stop the board's worker thread, if any."""
        if self.board_worker is not None:
            self.board_worker.close()

    def path_px(self, q_now: FloatArray) -> FloatArray:
        """(K, 2) the drawn path in the current image (Algorithm 1, line 3)."""
        if self.path is None:
            raise PerceptionError("ImageEstimator used before start")
        return self.path.in_image(self.board_now(q_now))

    # -- the scan -------------------------------------------------------------------------------
    def start(
        self, frame: msg.EndoscopeFrame, scan: msg.BScan | None, q_cmd: FloatArray
    ) -> StepEstimate:
        """The first frame, on which the path is drawn.

        The markers are searched in the whole image and the model is registered on them from the
        commanded configuration.
        """
        image = decode_frame(frame)
        t0 = time.perf_counter()
        board = self.board_detector.detect(image)
        if not board.ok:
            raise PerceptionError(f"the board is not seen in the drawing frame: {board.reason}")
        offset = self.config.robot.sheath_radius_mm
        self.path = PlanePath(self.drawn_px, board, self.model.camera, offset_mm=offset)
        board_s = time.perf_counter() - t0
        q_cmd = np.asarray(q_cmd, dtype=float)
        t1 = time.perf_counter()
        model_uv = self.registrar.project_markers(q_cmd[:3])
        det = detect_markers(image, self.detector_settings, None)
        self.last_detections = det
        initial = np.where(np.isfinite(det.uv_px), det.uv_px, model_uv)
        if not np.all(np.isfinite(initial)):
            raise PerceptionError("the markers are neither seen nor projectable in the first frame")
        self.tracker = MarkerTracker(initial, self.tracker_settings)
        updated = self.tracker.update(det)
        tracked = self.tracker.state(updated)
        # The model's first guess may be far off (backlash, lengths): converge fully once.
        registrar = self.registrar
        reg = registrar.register(q_cmd[:3], tracked.uv_px, tracked.sigma_px)
        for _ in range(5):
            reg = registrar.register(reg.q_ins, tracked.uv_px, tracked.sigma_px, q_cmd[:3])
        detection = self._contact(scan)
        contact = detection.state if detection is not None else ContactState.NO_OBJECT
        if self.config.perception.board_worker:
            self.board_worker = BoardWorker(self.board_detector)
        self._latest = _Latest(
            board=board, board_camera_mm=_camera_mm(q_cmd), contact=contact, q_ins=reg.q_ins,
            encoder_offset=reg.q_ins - q_cmd[:3] if np.all(updated) else np.zeros(3),
        )  # fmt: skip
        return self._estimate(q_cmd, q_cmd, tracked, reg, detection, board,
                              time.perf_counter() - t1, board_s, True)  # fmt: skip

    def step(self, q_cmd: FloatArray, dq_cmd: FloatArray, frame: msg.EndoscopeFrame | None,
             scan: msg.BScan | None, q_frame: FloatArray | None = None,
             q_now: FloatArray | None = None) -> StepEstimate:  # fmt: skip
        """After the motion of command q_cmd (increment dq_cmd): the newest images, if any.

        ``q_frame`` and ``q_now`` are the configurations of the motors (joint states through the
        mapping) when the frame was exposed and now; the frame's measurements are carried to now
        by the model's displacement between the two (default: none, the frame is taken as now).
        ``q_now`` is also the encoders' prior of the registration (default: q_cmd).
        """
        latest, tracker = self._latest, self.tracker
        if latest is None or tracker is None:
            raise PerceptionError("ImageEstimator.step before start")
        q_cmd = np.asarray(q_cmd, dtype=float)
        q_now = q_cmd if q_now is None else np.asarray(q_now, dtype=float)
        since_frame = np.zeros(5) if q_frame is None else q_now - np.asarray(q_frame, dtype=float)
        image = decode_frame(frame) if frame is not None else None
        t0 = time.perf_counter()
        reg_ = self.registrar
        # Predict: the model's image displacement of the markers for the commanded increment.
        prior = np.clip(latest.q_ins + np.asarray(dq_cmd, dtype=float)[:3], reg_.q_min, reg_.q_max)
        now_uv = reg_.project_markers(prior)
        predicted = tracker.predict(now_uv - reg_.project_markers(latest.q_ins))
        det = None
        if image is not None:
            # Where the markers were when the frame was exposed, by the model.
            shift = now_uv - reg_.project_markers(prior - since_frame[:3])
            found = detect_markers(image, self.detector_settings, predicted - shift)
            self.last_detections = found
            det = MarkerDetections(found.uv_px + shift, found.pixels)
        updated = tracker.update(det)
        tracked = tracker.state(updated)
        # While a marker is lost the images say less: the encoders' prior then carries the offset
        # the markers showed when last seen (backlash, lengths). Only then, so that the prior
        # never follows the estimate it restrains.
        seen = not np.any(tracked.frames_lost > 0)
        centre = q_now[:3] + (0.0 if seen else latest.encoder_offset)
        scale = 1.0 if seen else self.config.perception.registration.lost_prior_scale
        reg = reg_.register(prior, tracked.uv_px, tracked.sigma_px, centre, scale)
        latest.q_ins = reg.q_ins
        if np.all(updated):
            latest.encoder_offset += OFFSET_GAIN * (reg.q_ins - q_now[:3] - latest.encoder_offset)
        detection = self._contact(scan)
        if detection is not None:
            latest.contact = detection.state
        control_s = time.perf_counter() - t0
        board, board_s = self._board(image, _camera_mm(q_now - since_frame))
        return self._estimate(q_cmd, q_now, tracked, reg, detection, board, control_s, board_s,
                              image is not None)  # fmt: skip

    def _estimate(self, q_cmd: FloatArray, q_now: FloatArray, tracked: TrackedMarkers,
                  reg: Registration,
                  detection: ContactDetection | None, board: BoardObservation | None,
                  control_s: float, board_s: float, new_frame: bool) -> StepEstimate:  # fmt: skip
        latest = self._latest
        if latest is None:
            raise PerceptionError("ImageEstimator used before start")
        q_est = np.concatenate([reg.q_ins, q_cmd[3:5]])
        return StepEstimate(
            q_ins=reg.q_ins,
            probe=self.model.probe(q_est),
            markers=tracked,
            registration=reg,
            contact=latest.contact,
            contact_detection=detection,
            m=latest.board.m.copy(),
            path_px=self.path_px(q_now),
            board=board,
            control_path_s=control_s,
            board_s=board_s,
            new_frame=new_frame,
        )
