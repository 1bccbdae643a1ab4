"""Typed, validated configuration: YAML files in ``configs/`` with dotted ``--set`` overrides.

Every model is frozen and refuses unknown keys. Field names carry their units. Loading turns any
problem into a :class:`~octscan.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from octscan.errors import ConfigError

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "default.yaml"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, validate_default=True)


def _finite_vector(values: list[float], size: int) -> list[float]:
    if len(values) != size:
        raise ValueError(f"needs {size} values, got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError("must be finite (no NaN or inf)")
    return values


def _unit_vector(values: list[float]) -> list[float]:
    _finite_vector(values, 3)
    norm = math.sqrt(sum(v * v for v in values))
    if norm < 1e-9:
        raise ValueError("must not be the zero vector")
    return [v / norm for v in values]


class CameraConfig(_Model):
    """Pinhole intrinsics of the endoscope camera (docs/interpretations.md#camera)."""

    width_px: int = Field(640, gt=0)
    height_px: int = Field(480, gt=0)
    fx_px: float = Field(320.0, gt=0)
    fy_px: float = Field(320.0, gt=0)
    cx_px: float = 319.5
    cy_px: float = 239.5


class RobotConfig(_Model):
    """Geometry, ranges and velocity limits of the robot (Sections II-A and V)."""

    bending_length_mm: float = Field(18.5, gt=0)
    probe_length_mm: float = Field(25.0, gt=0)
    sheath_radius_mm: float = Field(0.5, ge=0)
    channel_position_mm: list[float] = [-7.0, 5.0, 0.0]
    channel_axis: list[float] = [0.17365, 0.0, 0.98481]
    bending_tendon_offset_mm: float = Field(1.2, gt=0)
    endoscope_bending_length_mm: float = Field(185.0, gt=0)
    endoscope_tendon_offset_mm: float = Field(6.0, gt=0)
    q_min: list[float] = [-4.71, -2.1, 0.0, -30.0, -30.0]
    """[alpha_rad, beta_rad, d_mm, q_x_mm, q_y_mm]."""
    q_max: list[float] = [6.28, 2.1, 100.0, 30.0, 30.0]
    dq_max: list[float] = [0.157, 0.157, 2.0, 2.0, 2.0]
    """|Delta q| per step, same units as q."""
    q_initial: list[float] = [-3.14159, 0.9, 55.0, 0.0, 0.0]

    @field_validator("channel_position_mm", "q_min", "q_max", "dq_max", "q_initial", mode="after")
    @classmethod
    def _check_vectors(cls, v: list[float], info: Any) -> list[float]:
        return _finite_vector(v, 3 if info.field_name == "channel_position_mm" else 5)

    @field_validator("channel_axis", mode="after")
    @classmethod
    def _check_axis(cls, v: list[float]) -> list[float]:
        return _unit_vector(v)

    @model_validator(mode="after")
    def _check_ranges(self) -> RobotConfig:
        lo, hi = np.array(self.q_min), np.array(self.q_max)
        if np.any(lo >= hi):
            raise ValueError("q_min: must be below q_max for every joint")
        if np.any(np.array(self.dq_max) <= 0):
            raise ValueError("dq_max: must be > 0 for every joint")
        q0 = np.array(self.q_initial)
        if np.any(q0 < lo) or np.any(q0 > hi):
            raise ValueError("q_initial: must lie within [q_min, q_max]")
        return self


WEIGHT_MAX = 1e9
"""A task weight of eq. (6) above this (or not finite) is refused: the QP's data stay finite."""
ETA_MAX_MM = 10.0
"""|eta| above this [mm per step] is refused: five times d's own step bound at the paper's 2 mm."""


class WeightsConfig(_Model):
    """chi of eq. (6)."""

    orientation: float = Field(1.0, ge=0, le=WEIGHT_MAX, allow_inf_nan=False)
    image: float = Field(1.0, ge=0, le=WEIGHT_MAX, allow_inf_nan=False)
    depth: float = Field(1.0, ge=0, le=WEIGHT_MAX, allow_inf_nan=False)
    camera: float = Field(1e-5, ge=0, le=WEIGHT_MAX, allow_inf_nan=False)
    regularization: float = Field(1e-6, gt=0, le=WEIGHT_MAX, allow_inf_nan=False)
    smoothing: float = Field(0.0, ge=0, le=WEIGHT_MAX, allow_inf_nan=False)
    """Not in eq. (6): the damping of Delta q changes between steps (control/tasks/smoothing.py,
    docs/interpretations.md); 0 leaves the term out."""


class EtaConfig(_Model):
    """eta_1, eta_2, eta_3 of Section IV-D [mm per step]."""

    no_object_mm: float = Field(2.0, gt=0, le=ETA_MAX_MM, allow_inf_nan=False)
    near_mm: float = Field(0.2, gt=0, le=ETA_MAX_MM, allow_inf_nan=False)
    contact_mm: float | None = Field(None, ge=-ETA_MAX_MM, lt=0, allow_inf_nan=False)
    """eta_3, the retraction of a contact step. null: Section V's -0.1 in every perception mode
    (the contact hysteresis, control.contact_hysteresis, keeps the contact with it;
    docs/interpretations.md, Contact and tissue)."""


class ContactHysteresisConfig(_Model):
    """When a contact step retracts by eta_3 (control/contact_hysteresis.py)."""

    enabled: bool = True
    """false: at every contact step, Section IV-D as written (the chattering of Fig. 4 (d))."""
    release_mm: float = Field(0.1, ge=0, le=ETA_MAX_MM, allow_inf_nan=False)
    """Retract once the controller's estimate of its push since the contact began exceeds this."""
    dwell_steps: int | None = Field(None, ge=0)
    """Retract after this many contact steps without a retraction; 0: only on the estimate.
    null: the mode's default, 30 with perception.mode model, 0 with images
    (docs/interpretations.md, Contact and tissue)."""
    relief: bool = True
    """A retraction after which contact is still detected is followed by another."""
    regulate_penetration: bool = True
    """In contact, regulate the penetration the OCT B-scan measures to penetration_setpoint_mm
    (control/contact_hysteresis.py); false: the rules above alone, whatever is measured."""
    penetration_setpoint_mm: float | None = Field(None, gt=0, le=ETA_MAX_MM, allow_inf_nan=False)
    """eta = setpoint - measured penetration, bounded to [eta_3, setpoint] [mm]. null: the mode's
    default, 0.05 with perception.mode model, off with images (the contact arc reads ~0.09 mm on
    the twin's rigid board; docs/interpretations.md, Contact and tissue)."""


class SolverConfig(_Model):
    """osqp settings and the acceptance tolerances of the KKT check."""

    eps_abs: float = Field(1e-5, gt=0)
    eps_rel: float = Field(1e-5, gt=0)
    max_iter: int = Field(100, gt=0)
    check_termination: int = Field(10, gt=0)
    primal_tol: float = Field(1e-7, gt=0)
    dual_tol: float = Field(1e-9, gt=0)
    x_correction_tol: float = Field(1e-6, gt=0)
    active_slack: float = Field(1e-3, gt=0)


class ControlConfig(_Model):
    """The controller and Algorithm 1."""

    weights: WeightsConfig = WeightsConfig()
    eta: EtaConfig = EtaConfig()
    contact_hysteresis: ContactHysteresisConfig = ContactHysteresisConfig()
    normal_filter_gain: float = Field(0.01, gt=0, le=1, allow_inf_nan=False)
    """Gain of the first-order filter on the tissue normal m (control/normal_filter.py); 1: m as
    each step estimates it (the paper)."""
    lens_step_bound_mm: float | None = Field(None, gt=0, allow_inf_nan=False)
    """Limit the lens' motion along the tissue per tracking step to this [mm]
    (control/limits/lens_step.py). null: path.bscan_spacing_mm in perception.mode images when it
    is below path.spacing_mm, no limit otherwise (docs/interpretations.md, B-scan spacing)."""
    lens_step_bound: bool = True
    """false: no limit on the lens' motion along the tissue, whatever lens_step_bound_mm says."""
    max_push_mm: float | None = Field(None, gt=0, allow_inf_nan=False)
    """Never command the lens further than this past the tissue surface the controller believes
    in [mm]: a row of the QP on the predicted push -m^T J_r Delta q, re-solved for the
    kinematics' curvature and checked on the model (control/limits/push.py;
    docs/interpretations.md, the push bound). 0.5 is the value measured in docs/results.md.
    null (the default for now): no bound, eq. (6) as the paper writes it, where the soft contact
    task lets a far image error push the tissue by millimetres."""
    horizon_steps: float = Field(5.0, gt=1.0)
    visibility_rect_px: list[float] = [40.0, 40.0, 600.0, 440.0]
    """(u_min, v_min, u_max, v_max) in the current image."""
    use_thresholds: bool = True
    orientation_threshold: float = Field(0.1, gt=0)
    image_threshold_px: float = Field(10.0, gt=0)
    initial_positioning_steps: int = Field(30, ge=0)
    max_steps: int = Field(3000, gt=0)
    stall_timeout_s: float = Field(3.0, gt=0)
    """No progress on k (Algorithm 1's desired point) for this long after the initial positioning
    ends the scan ``stalled``, its reason the constraints that held it back. ``sim run`` counts
    simulated time (steps x ``twin.control_period_s``), the controller its own clock and as many
    steps at the control period (a loop starved of the cores is late, not stalled). 3 s is 150
    steps at 50 Hz; the longest any point of Table I's 40 runs took is 22 (docs/controller.md)."""
    qp_hold_fault_steps: int = Field(5, ge=1, le=50)
    """The live scan ends in fault after this many consecutive steps without a verified QP
    solution (each moves nothing: Delta q = 0, control/verified_solver.py); fewer hold and go
    on, as ``sim run`` does. On a busy host a live step's solution occasionally failed to verify
    ("solved inaccurate", the exact fallback too) where the next one did. 5 is 0.1 s at 50 Hz."""
    home_lift_mm: float = Field(3.0, gt=0, le=20)
    """How far ``octscan home`` first lifts the lens off the tissue, along its normal m."""
    visibility_reconfigure: bool = True
    """When eq. (20) holds the probe at an edge of ``visibility_rect_px`` for
    ``visibility_hold_steps`` steps at one point, lift off along m (``home_lift_mm``), move in
    joint space to a configuration with the lens on the next reachable point inside the
    rectangle, descend, and resume (control/reconfigure.py); false: the probe stays held."""
    visibility_hold_steps: int = Field(10, ge=1)
    """Steps at one point with a visibility row active before the lift-and-reconfigure."""
    visibility_lookahead_points: int = Field(30, ge=1)
    """How many path points ahead of the held one the reconfiguration may aim at; those passed
    over are skipped, ``unreachable inside the visibility rectangle``."""
    visibility_search_max_iterations: int = Field(2000, ge=1, le=1_000_000)
    """The SLSQP iterations one lift-and-reconfigure's search may spend over all its candidate
    points, IK starts and motion projections (control/reconfigure.py, ``SearchBudget``); once
    spent it tries no further point and finds no plan. A count, not a time: the scan's and the
    path check's plans are the same on any machine, however loaded (docs/results.md)."""
    solver: SolverConfig = SolverConfig()

    @field_validator("visibility_rect_px", mode="after")
    @classmethod
    def _check_rect(cls, v: list[float]) -> list[float]:
        _finite_vector(v, 4)
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError("needs u_min < u_max and v_min < v_max")
        return v


class OctConfig(_Model):
    """The OCT probe as the contact model sees it."""

    perception_depth_mm: float = Field(3.0, gt=0)
    """Range beyond the sheath within which tissue is seen (Section V uses 3 mm)."""


class SceneConfig(_Model):
    """The tissue: a plane seen by the initial camera F_c0."""

    normal: list[float] = [-0.5, 0.0, -0.866025]
    """m in F_c0, pointing out of the tissue towards the camera; normalized on load."""
    tissue_depth_mm: float = Field(90.0, gt=0)
    """Distance from F_c0 along its optical axis to the tissue plane."""

    @field_validator("normal", mode="after")
    @classmethod
    def _check_normal(cls, v: list[float]) -> list[float]:
        m = _unit_vector(v)
        # The plane passes through (0, 0, depth); the camera at the origin sees its front face
        # only if m points back towards it: m . (0 - P0) > 0, i.e. m_z < 0.
        if m[2] >= -1e-3:
            raise ValueError(
                "must point towards the camera (negative z in F_c0): the camera "
                "would see the tissue edge-on or from behind"
            )
        return m


class PathConfig(_Model):
    """The desired scan path."""

    kind: Literal["circle", "image_polyline"] = "circle"
    radius_mm: float = Field(30.0, gt=0)
    """Circle radius (the paper's is 30 mm)."""
    image_points: list[list[float]] = []
    """[[u, v], ...] in pixels of the initial endoscope image (kind ``image_polyline``)."""
    spacing_mm: float = Field(1.0, gt=0)
    """Distance between consecutive desired points on the tissue (Algorithm 1's points)."""
    bscan_spacing_mm: float = Field(0.1, gt=0)
    """Largest step of the desired point between consecutive tracking B-scans, on the tissue:
    between two desired points the desired point advances by at most this per tracking step
    (:mod:`octscan.control.sub_points`). At or above ``spacing_mm``: one tracking step per
    desired point, as in the paper (Table I and the path check use that)."""

    @field_validator("image_points", mode="after")
    @classmethod
    def _check_points(cls, v: list[list[float]]) -> list[list[float]]:
        for i, point in enumerate(v):
            if len(point) != 2:
                raise ValueError(f"point {i} needs 2 values [u, v], got {len(point)}")
            if not all(math.isfinite(x) for x in point):
                raise ValueError(f"point {i} is not finite")
        return v


class SimConfig(_Model):
    """The kinematic simulation and its optional errors (Section V, Table I)."""

    seed: int = 0
    normal_noise_cone_deg: float = Field(0.0, ge=0, le=180)
    """psi: full aperture of the cone in which the controller's m is disturbed each step."""
    normal_noise_sampling: Literal["uniform_angle", "uniform_solid_angle"] = "uniform_angle"
    """How the disturbed m is drawn inside the cone (docs/interpretations.md)."""
    image_noise_px: float = Field(0.0, ge=0)
    """Standard deviation of the noise on the measured image positions."""
    # The model errors of the true robot. null: the mode's default, none in perception.mode
    # model, the twin's (octscan.world.model_errors.TWIN_MODEL_ERRORS) in perception.mode images.
    backlash_bending_tendon_mm: float | None = Field(None, ge=0)
    backlash_endoscope_tendon_mm: float | None = Field(None, ge=0)
    jc_scale_error: float | None = Field(None, gt=0)
    """The true J_c is the controller's scaled by this..."""
    jc_rotation_error_deg: float | None = None
    """...and rotated by this about the optical axis."""
    tissue: Literal["rigid", "penetrable", "compliant"] = "rigid"
    """rigid: the instrument deflects and the sheath rests on the surface when the model would
    push it in (the paper's board); penetrable: the probe goes wherever the kinematics put it;
    compliant: as penetrable, and the digital twin's tissue flattens under the probe (its images
    show it and its ground truth reports the penetration)."""
    transport: Literal["inprocess", "bridge"] = "inprocess"
    """inprocess: the true robot runs inside ``sim run``; bridge: a ``bridge-sim`` process, driven
    over zenoh in lock-step (or real time, see twin.time_mode)."""
    bridge_process: Literal["spawn", "connect"] = "spawn"
    """With transport bridge: start a bridge-sim process (on a free loopback port) or connect to
    the one at bridge.endpoint (or bridge.zenoh_config)."""
    bending_length_error_mm: float | None = None
    """The true bending section is this much longer than the model's (model error of the twin)."""
    probe_length_error_mm: float | None = None
    """The true probe (bending tip to lens) is this much longer than the model's."""
    focal_error_ratio: float | None = Field(None, gt=0)
    """The true camera's focal lengths are the calibrated ones times this."""
    principal_point_error_px: list[float] | None = None
    """The true principal point is the calibrated one plus this."""

    @field_validator("principal_point_error_px", mode="after")
    @classmethod
    def _pp(cls, v: list[float] | None) -> list[float] | None:
        return None if v is None else _finite_vector(v, 2)


class TwinRenderConfig(_Model):
    """What the twin's endoscope images show besides the clean scene."""

    glints: bool = False
    """Specular highlights on the wet tissue and the probe."""
    noise_sigma_dn: float = Field(0.0, ge=0)
    """Sensor noise standard deviation [8-bit digital numbers]."""
    occluded_marker: int = Field(-1, ge=-1, le=1)
    """Marker (0 at the lens, 1 25 mm behind) partly covered by an occluder; -1 for none."""
    occluded_fraction: float = Field(0.0, ge=0, le=1)
    hide_marker: int = Field(-1, ge=-1, le=1)
    """Marker covered entirely (a mucus blob) in frames hide_from_frame .. + hide_frames - 1;
    -1 for none: a marker lost for a while mid-scan."""
    hide_from_frame: int = Field(0, ge=0)
    """header.seq of the first frame in which ``hide_marker`` is covered."""
    hide_frames: int = Field(0, ge=0)


class TwinConfig(_Model):
    """The digital twin behind ``octscan bridge-sim``: clocks, low-level control, outputs."""

    time_mode: Literal["realtime", "lockstep"] = "realtime"
    """realtime: the twin runs on the wall clock; lockstep: a client advances simulated time."""
    camera_rate_hz: float = Field(30.0, gt=0, le=240)
    oct_rate_hz: float = Field(50.0, gt=0, le=1000)
    joint_rate_hz: float = Field(500.0, ge=200, le=5000)
    """Low-level joint position control loop."""
    state_rate_hz: float = Field(100.0, gt=0, le=1000)
    """JointState and GroundTruth publication."""
    control_period_s: float = Field(0.02, gt=0, le=1)
    """Simulated time per controller step when ``sim run`` drives the twin in lock-step."""
    joint_speed_max: list[float] = [10.0, 12.0, 120.0, 10.0, 10.0]
    """Speed limits of the joints x [rad/s, mm/s, mm/s, mm/s, mm/s]."""
    watchdog_s: float = Field(0.1, gt=0, le=10)
    """No valid command for this long: hold position."""
    command_latch_s: float = Field(0.3, gt=0, le=60)
    """Commanded (no Hold, no E-stop) and no accepted command for this long: latch the
    ``command_timeout`` fault until an operator acknowledges it (protocol minor 1)."""
    frame_encoding: Literal["jpeg", "png", "bgr8"] = "jpeg"
    jpeg_quality: int = Field(90, ge=10, le=100)
    bscan_encoding: Literal["mono8", "png"] = "mono8"
    render: TwinRenderConfig = TwinRenderConfig()

    @field_validator("joint_speed_max", mode="after")
    @classmethod
    def _speeds(cls, v: list[float]) -> list[float]:
        _finite_vector(v, 5)
        if min(v) <= 0:
            raise ValueError("every joint speed limit must be > 0")
        return v


class BridgeConfig(_Model):
    """How the backend and a robot bridge meet over zenoh (shared/PROTOCOL.md)."""

    robot_id: str = Field("twin", pattern=r"^[a-z][a-z0-9_]{0,63}$")
    """The <robot> segment of every key."""
    endpoint: str = "tls/127.0.0.1:7447"
    """The bridge listens here and the backend connects here (peer mode, no scouting).
    ``tls/...`` (the default): mutual TLS with the certificates of ``tls_dir`` and access control
    by role (:mod:`octscan.bridge.acl`); ``tcp/...``: plain zenoh, anyone on the host joins."""
    zenoh_config: str = ""
    """A zenoh JSON5 file (configs/zenoh/) that replaces ``endpoint``: a router, several hosts."""
    tls_dir: str = ""
    """A directory of ``ca.pem`` and ``<role>.pem`` / ``<role>-key.pem`` (bridge, controller,
    web: :mod:`octscan.bridge.pki`): every zenoh link TLS with client certificates of that CA,
    the endpoints ``tls/...``. ``octscan demo`` makes one per run. Empty: with ``tls/``
    endpoints, ``<user config dir>/tls``, made on first use; with ``tcp/`` ones, no TLS."""
    heartbeat_period_s: float = Field(0.02, gt=0, le=1)
    heartbeat_timeout_s: float = Field(0.1, gt=0, le=10)
    """No heartbeat for this long: the other side is lost."""
    connect_timeout_s: float = Field(10.0, gt=0)
    """How long ``sim run`` waits for its bridge to come up."""


class ControllerConfig(_Model):
    """``octscan controller``: the real-time process, and how the web process reaches it."""

    endpoint: str = "tls/127.0.0.1:7448"
    """The controller listens here (peer mode, loopback) and the web process connects here as
    well as to ``bridge.endpoint``. Unused with ``bridge.zenoh_config`` (a router joins all)."""
    key_file: str | None = None
    """The secret the web process signs its requests to the controller with (HMAC-SHA256);
    default ``<user config dir>/controller.key``, made (mode 0600) when missing. Copy it to
    the web process's host when the two run apart."""
    query_timeout_s: float = Field(2.0, gt=0, le=60)
    """How long the web process waits for the controller's answer to a request."""
    state_period_s: float = Field(0.1, gt=0, le=5)
    """The controller publishes its state this often (and at once on a scan's change)."""
    lease_silent_after_s: float = Field(1.0, gt=0, le=60)
    """No word on the control lease from the web process for this long (it stopped, or its
    link did): the controller counts the lease as lost and a running scan pauses."""
    request_max_age_s: float = Field(30.0, gt=0)
    """A signed request older than this (or from this far in the future) is refused: the
    hosts' clocks must agree within it."""


class MarkerConfig(_Model):
    """The probe's two coloured markers and their Kalman filter (Section VI-A)."""

    hsv_ranges: list[list[list[int]]] = [
        [[40, 110, 40], [85, 255, 255]],
        [[90, 110, 40], [130, 255, 255]],
    ]
    """Per marker (0 at the lens, 1 25 mm behind), the OpenCV HSV [low, high] it is segmented by
    (H in 0..180)."""
    offsets_from_lens_mm: list[float] = [0.0, 25.0]
    """Where each marker's centre sits on the instrument, measured back from the lens along it."""
    min_pixels: int = Field(6, ge=1)
    """Fewer segmented pixels than this: the marker is lost in that frame."""
    search_radius_px: float = Field(40.0, gt=0)
    """Half-size of the window searched around the filter's prediction (whole frame: lost)."""
    detection_sigma_px: float = Field(1.0, gt=0)
    """Standard deviation of a detected centre (R of the Kalman filter)."""
    process_sigma_px: float = Field(2.0, gt=0)
    """Standard deviation of the model's prediction per control step (Q): backlash, lengths."""
    gate_sigmas: float = Field(6.0, gt=0)
    """A detection farther than this many standard deviations from the prediction is refused."""

    @field_validator("hsv_ranges", mode="after")
    @classmethod
    def _ranges(cls, v: list[list[list[int]]]) -> list[list[list[int]]]:
        if len(v) != 2:
            raise ValueError(f"needs one [low, high] range per marker (2), got {len(v)}")
        for i, pair in enumerate(v):
            if len(pair) != 2 or any(len(x) != 3 for x in pair):
                raise ValueError(f"marker {i}: needs [[h, s, v], [h, s, v]]")
            if any(not 0 <= c <= 255 for x in pair for c in x) or any(
                lo > hi for lo, hi in zip(pair[0], pair[1], strict=True)
            ):
                raise ValueError(f"marker {i}: every bound in 0..255 and low <= high")
        return v

    @field_validator("offsets_from_lens_mm", mode="after")
    @classmethod
    def _offsets(cls, v: list[float]) -> list[float]:
        _finite_vector(v, 2)
        if abs(v[1] - v[0]) < 1.0:
            raise ValueError("the two markers must be >= 1 mm apart to fix the probe's direction")
        return v


class RegistrationConfig(_Model):
    """The registration QP of eqs. (21)-(22): q_ins = [alpha, beta, d] from the markers."""

    iterations: int = Field(3, ge=1, le=50)
    """Gauss-Newton passes per step, each one QP (22) linearized at the latest estimate."""
    damping_px2: float = Field(1.0e-2, ge=0)
    """Weight of ||Delta q_ins||^2 added to M_reg: keeps the QP positive definite where a
    marker's motion does not see a joint (alpha with beta near 0)."""
    prior_sigma: list[float] | None = [0.05, 0.05, 1.0]
    """[alpha_rad, beta_rad, d_mm]: standard deviation of the joint encoders' configuration as a
    prior of the registration (null: the images alone, eq. 22 as printed)."""

    lost_prior_scale: float = Field(0.2, gt=0, le=1)
    """While a marker is lost, the prior's standard deviations times this: with one marker or
    none the images no longer fix q_ins, and the encoders, corrected by the offset the markers
    showed when last seen, are trusted more (the model-only update of Section VI-A)."""

    @field_validator("prior_sigma", mode="after")
    @classmethod
    def _sigma(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 3 or not all(math.isfinite(x) and x > 0 for x in v)):
            raise ValueError("needs 3 positive numbers [alpha_rad, beta_rad, d_mm], or null")
        return v


class BoardConfig(_Model):
    """The ChArUco board on the tissue (Section VI: the QR board), as OpenCV describes it."""

    squares_x: int = Field(9, ge=3)
    squares_y: int = Field(7, ge=3)
    square_mm: float = Field(10.0, gt=0)
    marker_mm: float = Field(7.5, gt=0)
    dictionary: str = Field("DICT_4X4_50", pattern=r"^DICT_(4X4|5X5|6X6|7X7)_(50|100|250|1000)$")
    """An OpenCV predefined ArUco dictionary."""

    @model_validator(mode="after")
    def _check_marker(self) -> BoardConfig:
        if self.marker_mm >= self.square_mm:
            raise ValueError("marker_mm: must be smaller than square_mm")
        return self


class OctContactConfig(_Model):
    """Calibration of the B-scan contact detection (Section VI-B)."""

    marker_thickness_mm: float = Field(0.08, ge=0)
    """h_m: thickness of the marker sleeve crossed by the beam (the sheath's h_s comes from the
    B-scan's layout and ``robot.sheath_radius_mm``)."""
    # The detector's thresholds (octscan.perception.oct_contact.ContactDetectorSettings says why
    # each default is what it is).
    threshold: int = Field(120, ge=1, le=255)
    """Grey level of a white pixel."""
    background_margin: int = Field(40, ge=0, le=255)
    """A white pixel also exceeds its row's lower quartile by this [grey] (ghost lines)."""
    min_neighbours: int = Field(3, ge=0, le=8)
    """Fewer white neighbours (of 8): a noise pixel."""
    min_group_px: int = Field(20, ge=1)
    """Smaller connected groups are dropped."""
    streak_fraction: float = Field(0.6, gt=0, le=1)
    """An A-line white over more than this fraction of the kept rows is a streak."""
    surface_rise_grey: float = Field(20.0, ge=0)
    """The profile rise below the band that tells a surface seen from one touching it."""
    contact_tolerance_px: float = Field(0.5, ge=0)
    """CONTACT when h_i is within this of the first row kept [rows]."""


class PerceptionConfig(_Model):
    """Where the controller's observations come from (Section VI)."""

    mode: Literal["model", "images"] = "model"
    """model: the core's loop on ground truth (Section V); images: the twin's endoscope frames and
    B-scans through markers, registration, OCT contact detection and the board (Section VI)."""
    markers: MarkerConfig = MarkerConfig()
    registration: RegistrationConfig = RegistrationConfig()
    board: BoardConfig = BoardConfig()
    oct: OctContactConfig = OctContactConfig()
    board_worker: bool = False
    """true: the board runs on its own thread at the camera rate, off the control path, and the
    loop takes its newest result (the service); false: right after each new frame's control
    path, deterministic (``sim run``)."""


class AuthConfig(_Model):
    """Who may use the service (octscan.service.access)."""

    enabled: bool = True
    """Off only for a service nobody else can reach; every request is then an admin's."""
    tokens_file: str | None = None
    """The known tokens (their SHA-256 and role); None: ``<user config dir>/tokens.json``."""
    allowed_origins: list[str] = []
    """Origins a browser's WebSocket may come from; empty: the service's own URL (and
    localhost for 127.0.0.1)."""
    enable_timeout_s: float = Field(0.5, gt=0, le=10)
    """A console's dead-man enable signal missing this long pauses the running scan."""
    page_stall_s: float = Field(2.0, gt=0, le=60)
    """A console page whose main thread has not run for this long (frozen) stops sending its
    enable signal (its worker keeps the timer): the scan pauses ``enable_timeout_s`` later."""


class ServiceConfig(_Model):
    """``octscan serve``: where it listens and what it keeps."""

    host: str = "127.0.0.1"
    """Loopback by default: other hosts only when asked for."""
    port: int = Field(8000, ge=1, le=65535)
    viser_port: int = Field(8081, ge=0, le=65535)
    """The 3D view's port (0: no 3D view). viser listens on 127.0.0.1 whatever ``host`` says;
    browsers reach it through the service's ``/viewer/``."""
    allowed_hosts: list[str] | None = None
    """Host names a request's ``Host`` header may carry (``*.example.org`` for a domain's
    hosts, ``*`` for any); others get 400. Default: the names of ``host`` (127.0.0.1 and
    localhost for loopback); any when it listens on every interface (0.0.0.0 or ::), where the
    deployment must name its hosts."""
    recordings_dir: str = "out/scans"
    """Each scan's folder: its MCAP recording, metrics, timeline and report."""
    sensor_timeout_s: float = Field(0.2, gt=0, le=10)
    """No B-scan for this long during a scan: the scan stops in fault, the robot holds."""
    markers_lost_hold_frames: int = Field(5, ge=0, le=1000)
    """perception.mode images: a marker lost for more frames than this holds the scan (paused)
    until the operator resumes it; 0: never."""
    bridge_lost_after_s: float = Field(0.25, gt=0, le=10)
    """No bridge heartbeat for this long: the bridge is lost and a running scan ends in fault,
    latched until acknowledged. The service's own watchdog thread checks every 5 ms, so the loss
    is seen within this + 5 ms of the last heartbeat. Not the robot's safety (the bridge holds
    by itself within ``twin.watchdog_s``, 100 ms, of the last command): an alarm that must never
    be false, so well above the longest silence of a healthy bridge on a busy 2-core machine
    (docs/service.md, bench/bench_bridge_loss.py)."""
    path_check_budget_s: float = Field(1.5, gt=0, le=600)
    """A path check (a dry run in a worker process) decides what it can within this long; the
    points it has not reached by then come back "not checked"."""
    report_timeout_s: float = Field(120.0, gt=0, le=3600)
    """A scan's report (rendered in a worker process after the scan's end is said) is given up
    past this long, its worker killed; the scan's other files are written before it."""
    reconfigure_plan_budget_s: float = Field(5.0, gt=0, le=600)
    """A live scan's lift-and-reconfigure search (in a worker, the robot held meanwhile) given
    up past this long: the scan goes on as without it. 141 ms to 1.5 s measured in ``sim run``
    on a loaded machine; the first search also waits for its worker to start."""
    camera_stale_frames: int = Field(3, ge=0, le=1000)
    """perception.mode images: no endoscope frame for this many camera periods holds the robot
    (a gap event) until frames come again; 0: never."""
    penetration_limit_mm: float = Field(0.35, gt=0, le=10)
    """The sheath pressed into the tissue deeper than this, as the B-scan's contact arc tells:
    the probe retracts by ``retract_mm`` along the tissue normal and the scan holds (paused)."""
    retract_mm: float = Field(1.0, gt=0, le=10)
    """How far a retraction moves the lens away from the tissue, along the normal estimate."""
    auth: AuthConfig = AuthConfig()
    max_body_bytes: int = Field(4_000_000, ge=1024, le=100_000_000)
    """Larger request bodies are refused (413) before they are read."""
    max_ws_message_bytes: int = Field(65_536, ge=256, le=16_777_216)
    """Larger WebSocket messages from a client close its socket (1009)."""
    console_dir: str | None = None
    """The built browser console served at ``/`` (``npm run build``'s output); None: the
    checkout's ``frontend/dist``."""


class Config(_Model):
    """The whole configuration."""

    camera: CameraConfig = CameraConfig()
    robot: RobotConfig = RobotConfig()
    control: ControlConfig = ControlConfig()
    oct: OctConfig = OctConfig()
    scene: SceneConfig = SceneConfig()
    path: PathConfig = PathConfig()
    sim: SimConfig = SimConfig()
    twin: TwinConfig = TwinConfig()
    bridge: BridgeConfig = BridgeConfig()
    controller: ControllerConfig = ControllerConfig()
    perception: PerceptionConfig = PerceptionConfig()
    service: ServiceConfig = ServiceConfig()

    @model_validator(mode="after")
    def _check_path(self) -> Config:
        if self.path.kind == "image_polyline":
            if not self.path.image_points:
                raise ValueError("path.image_points: is empty; an image_polyline needs >= 1 point")
            w, h = self.camera.width_px, self.camera.height_px
            for i, (u, v) in enumerate(self.path.image_points):
                if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
                    raise ValueError(
                        f"path.image_points[{i}]: ({u:g}, {v:g}) is outside the {w}x{h} image"
                    )
        return self


def user_config_dir() -> Path:
    """``$XDG_CONFIG_HOME/octscan`` (``~/.config/octscan`` by default)."""
    import os

    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "octscan"


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``1e-3`` is a number, not the string "1e-3"."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _yaml_load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _parse_value(text: str) -> Any:
    try:
        return _yaml_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError("", f"cannot parse value {text!r} as YAML") from exc


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply one ``KEY=VALUE`` (dotted key, YAML value) to a nested dict, in place."""
    if "=" not in assignment:
        raise ConfigError(assignment, "an override must be KEY=VALUE")
    key, text = assignment.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(key, "is not a valid dotted key")
    node: dict[str, Any] = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(".".join(parts[: i + 1]), "is a value, not a section")
        node = child
    node[parts[-1]] = _parse_value(text)


def _dotted(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _from_validation_error(exc: ValidationError) -> ConfigError:
    err = exc.errors()[0]
    key = _dotted(tuple(err["loc"]))
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    msg = msg.removeprefix("Value error, ")
    # Model-level validators name their field first ("q_initial: ..."): complete the key.
    named = re.match(r"^([A-Za-z_][\w.\[\]]*): (.*)$", msg)
    if named:
        key = f"{key}.{named.group(1)}" if key else named.group(1)
        msg = named.group(2)
    return ConfigError(key, msg)


def config_error(exc: ValidationError) -> ConfigError:
    """A pydantic validation error as one ConfigError naming the key (dotted) and the problem."""
    return _from_validation_error(exc)


def load_config(path: Path | str | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (default: ``configs/default.yaml``) and apply ``--set`` overrides.

    The models' own defaults equal ``configs/default.yaml`` (a test keeps them so); they stand
    in for it when octscan runs from an installed wheel without the repository's ``configs/``.
    """
    data = (
        {}
        if path is None and not DEFAULT_CONFIG.is_file()
        else _read_yaml(Path(path or DEFAULT_CONFIG))
    )
    for assignment in overrides or []:
        apply_override(data, assignment)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(exc) from exc


def _read_yaml(source: Path) -> dict[str, Any]:
    try:
        text = source.read_text()
    except OSError as exc:
        raise ConfigError("", f"cannot read config file {source}: {exc.strerror}") from exc
    try:
        data = _yaml_load(text) or {}
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{source} is not valid YAML") from exc
    if not isinstance(data, dict):
        raise ConfigError("", f"{source} must hold a mapping of sections")
    return data
