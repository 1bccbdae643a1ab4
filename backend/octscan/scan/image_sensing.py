"""``perception.mode: images``: a scan observed through the twin's images (Section VI).

The observations come from the twin's endoscope frames and B-scans; the metrics from its ground
truth.

The path is drawn in pixels on the first endoscope frame (for a circle: where the calibrated
camera sees the scenario's circle; for an image polyline: the given pixels, resampled along the
tissue). The controller gets it back in each later frame from the board
(:class:`~octscan.perception.path_update.PlanePath`). For the metrics the same pixels are
back-projected through the twin's *true* camera from its true position at the start onto the
true lens-axis plane: that is the path the surgeon meant, and "the true path in the current
image" is its projection through the true camera from where the camera really is.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from octscan.bridge import messages as msg
from octscan.control.contact_state import ContactState
from octscan.errors import PerceptionError
from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.robot import ProbeKinematics
from octscan.perception.estimator import ImageEstimator, StepEstimate
from octscan.perception.joint_history import JointHistory
from octscan.perception.oct_penetration import penetration_mm
from octscan.scan.scenario import Scenario
from octscan.scan.sensing import Sensed, StepTruth
from octscan.types import FloatArray
from octscan.world.model_errors import true_camera
from octscan.world.scene import TissuePlane


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    c = float(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))
    return math.degrees(math.acos(c))


def back_project_from(
    camera: PinholeCamera, position_c0_mm: FloatArray, plane: TissuePlane, uv_px: FloatArray
) -> FloatArray:
    """Points of ``plane`` (K, 3) in F_c0 seen at pixels uv (K, 2) by a camera at ``position``."""
    rays = camera.rays(uv_px)
    denom = rays @ plane.m
    safe = np.where(denom != 0.0, denom, 1.0)
    dist = np.where(denom != 0.0, float(plane.m @ (plane.point_mm - position_c0_mm)) / safe, -1.0)
    missed = np.flatnonzero(~(dist > 0))
    if len(missed):
        raise PerceptionError(f"drawn path point {missed[0]}: its ray does not meet the tissue")
    return np.asarray(position_c0_mm, dtype=float)[None, :] + dist[:, None] * rays


class SensorPlant(Protocol):
    """What the images mode needs of a robot: the in-process twin, a bridge, a live robot."""

    joints: JointHistory

    def new_frame(self) -> msg.EndoscopeFrame | None: ...
    def new_bscan(self) -> msg.BScan | None: ...
    def ground_truth(self) -> msg.GroundTruth | None: ...
    def command(self, q_cmd: FloatArray) -> None: ...
    def close(self) -> None: ...


class ImageSensing:
    """The images-mode loop on a :class:`SensorPlant`; it closes the plant when it closes.

    The plant is given, never chosen here: ``sim run`` passes the twin in process or over zenoh
    (:func:`octscan.sim.runner.make_sensor_plant`), the service its live bridge, the replay a
    recording. (The in-process twin lives above this package; importing it here made ``scan``
    depend on ``twin`` and closed an import cycle through ``sim``.)
    """

    def __init__(self, scenario: Scenario, plant: SensorPlant) -> None:
        self.scenario = scenario
        self.plant: SensorPlant = plant
        try:
            self._start()
        except BaseException:
            self.plant.close()
            raise

    def _start(self) -> None:
        sc = self.scenario
        q0 = sc.q_initial
        camera0 = np.array([q0[3], q0[4], 0.0])
        self.drawn_px = np.array([sc.camera.project(p - camera0) for p in sc.path_axis_mm])
        if not np.all(np.isfinite(self.drawn_px)):
            raise PerceptionError("the path is not in front of the camera at the start")
        truth0 = self.plant.ground_truth()
        self.true_camera = true_camera(sc.config)
        self.true_path_mm = (
            sc.path_axis_mm
            if truth0 is None
            else back_project_from(
                self.true_camera,
                np.asarray(truth0.camera_position_c0_mm),
                sc.plane.offset(sc.config.robot.sheath_radius_mm),
                self.drawn_px,
            )
        )
        lim = sc.controller.limits
        self.estimator = ImageEstimator(sc.config, sc.model, lim.q_min, lim.q_max, self.drawn_px)
        frame = self.plant.new_frame()
        if frame is None:
            raise PerceptionError("the twin sent no endoscope frame to draw the path on")
        scan = self.plant.new_bscan()
        stamped = self.plant.joints.latest_stamped()
        self.reads: dict[str, int | None] = {
            "joint_stamp_ns": None if stamped is None else stamped[0],
            "frame_seq": frame.header.seq,
            "bscan_seq": None if scan is None else scan.header.seq,
        }
        """What the last sensing read: the joint state's stamp, the frame and B-scan taken."""
        self.last_frame: msg.EndoscopeFrame = frame
        """The newest endoscope frame received (for pictures of the scan)."""
        self.last_bscan: msg.BScan | None = scan
        self.estimate: StepEstimate = self.estimator.start(frame, scan, q0)

    # -- the Sensing interface ------------------------------------------------------------------
    def _sensed(self) -> Sensed:
        e = self.estimate
        det = e.contact_detection
        # The penetration the step's B-scan shows (its contact arc); None when none arrived.
        pressed = (
            None
            if det is None
            else penetration_mm(det, self.scenario.config.robot.sheath_radius_mm)
        )
        return Sensed(e.probe.n, e.probe.s_ck_px, e.contact, pressed)

    def initial(self) -> Sensed:
        return self._sensed()

    def sense(self, q_cmd: FloatArray, dq: FloatArray) -> Sensed:
        frame = self.plant.new_frame()
        scan = self.plant.new_bscan()
        self.last_frame = frame if frame is not None else self.last_frame
        self.last_bscan = scan if scan is not None else self.last_bscan
        mapping = self.scenario.mapping
        joints = self.plant.joints
        stamped = joints.latest_stamped()
        x_now = None if stamped is None else stamped[1]
        x_frame = joints.at(frame.header.stamp_ns) if frame is not None else None
        self.reads = {
            "joint_stamp_ns": None if stamped is None else stamped[0],
            "frame_seq": None if frame is None else frame.header.seq,
            "bscan_seq": None if scan is None else scan.header.seq,
        }
        self.estimate = self.estimator.step(
            q_cmd,
            dq,
            frame,
            scan,
            q_frame=None if x_frame is None else mapping.to_configuration(x_frame),
            q_now=None if x_now is None else mapping.to_configuration(x_now),
        )
        return self._sensed()

    def normal(self) -> FloatArray:
        return self.estimate.m

    def model(self, q_cmd: FloatArray) -> ProbeKinematics:
        return self.estimate.probe

    def desired_px(self, k: int) -> FloatArray:
        return np.asarray(self.estimate.path_px[k])

    def desired_path_px(self) -> FloatArray:
        """(K, 2) the whole drawn path in the current image, as the board carried it."""
        return np.asarray(self.estimate.path_px)

    def command(self, q_cmd: FloatArray) -> None:
        self.plant.command(q_cmd)

    def truth(self, k: int) -> StepTruth:
        gt = self.plant.ground_truth()
        e = self.estimate
        if gt is None:
            return self._estimated_truth(k)
        R = np.asarray(gt.probe_rotation_c0).reshape(3, 3)
        t_c0 = np.asarray(gt.probe_position_c0_mm)
        cam = np.asarray(gt.camera_position_c0_mm)
        n_true = R[:, 2]
        s_true = self.true_camera.project(t_c0 - cam)
        p_d_true = self.true_camera.project(self.true_path_mm[k] - cam)
        markers_true = np.asarray(gt.marker_uv_px).reshape(2, 2)
        marker_err = np.linalg.norm(e.markers.uv_px - markers_true, axis=1)
        perception = {
            "marker0_err_px": float(marker_err[0]),
            "marker1_err_px": float(marker_err[1]),
            "probe_position_err_mm": float(np.linalg.norm(e.probe.t_ck_oct - (t_c0 - cam))),
            "probe_direction_err_deg": _angle_deg(e.probe.n, n_true),
            "normal_err_deg": _angle_deg(e.m, np.asarray(gt.tissue_normal_c0)),
            "path_err_px": float(np.linalg.norm(e.path_px[k] - p_d_true)),
            "markers_seen": float(np.sum(e.markers.updated)),
            "marker0_frames_lost": float(e.markers.frames_lost[0]),
            "marker1_frames_lost": float(e.markers.frames_lost[1]),
            "perception_ms": e.control_path_s * 1e3,
            "board_ms": e.board_s * 1e3 if e.board is not None else math.nan,
        }
        gap = gt.gap_mm if gt.gap_mm < 1e8 else math.inf
        return StepTruth(
            t_c0_mm=t_c0,
            n=n_true,
            s_px=s_true,
            p_d_px=p_d_true,
            contact=ContactState(gt.contact_state),
            gap_mm=gap,
            pushed_mm=gt.penetration_mm,
            true_q=np.asarray(gt.q_true),
            perception=perception,
        )

    def _estimated_truth(self, k: int) -> StepTruth:
        """Without a ground truth (a real robot) the metrics can only be the estimates'."""
        e = self.estimate
        q = e.probe.q
        return StepTruth(
            t_c0_mm=e.probe.t_c0_oct,
            n=e.probe.n,
            s_px=e.probe.s_ck_px,
            p_d_px=np.asarray(e.path_px[k]),
            contact=e.contact,
            gap_mm=math.nan,
            pushed_mm=math.nan,
            true_q=np.asarray(q),
            perception={
                "markers_seen": float(np.sum(e.markers.updated)),
                "marker0_frames_lost": float(e.markers.frames_lost[0]),
                "marker1_frames_lost": float(e.markers.frames_lost[1]),
                "perception_ms": e.control_path_s * 1e3,
                "board_ms": e.board_s * 1e3 if e.board is not None else math.nan,
            },
        )

    def close(self) -> None:
        estimator = getattr(self, "estimator", None)
        if estimator is not None:
            estimator.close()
        self.plant.close()
