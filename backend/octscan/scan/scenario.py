"""Everything a scan needs, built once from a validated :class:`~octscan.config.Config`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan.config import Config
from octscan.control.algorithm1 import Thresholds
from octscan.control.contact_hysteresis import HysteresisSettings
from octscan.control.contact_state import EtaLevels
from octscan.control.controller import ActuatorLimits, ControllerParams
from octscan.control.osqp_solver import OsqpSettings
from octscan.control.qp import Weights
from octscan.control.verified_solver import Tolerances
from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.endoscope import straight_jc
from octscan.kinematics.instrument import InstrumentGeometry
from octscan.kinematics.mapping import JointMapping
from octscan.kinematics.robot import RobotModel, channel_rotation
from octscan.types import FloatArray
from octscan.world.scene import TissuePlane, circle_path, image_polyline_path, tissue_plane


@dataclass(frozen=True)
class Scenario:
    """The robot model, the scene, the path and the controller's parameters."""

    config: Config
    camera: PinholeCamera
    model: RobotModel
    mapping: JointMapping
    plane: TissuePlane
    path_surface_mm: FloatArray
    """Desired points on the tissue surface (K, 3), F_c0."""
    path_axis_mm: FloatArray
    """Desired positions of the probe's lens axis (K, 3): surface + sheath radius along m."""
    controller: ControllerParams
    thresholds: Thresholds
    osqp: OsqpSettings
    tolerances: Tolerances
    q_initial: FloatArray


def camera_from_config(config: Config) -> PinholeCamera:
    c = config.camera
    return PinholeCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width_px, c.height_px)


def model_from_config(config: Config, camera: PinholeCamera) -> RobotModel:
    r = config.robot
    return RobotModel(
        camera=camera,
        instrument=InstrumentGeometry(r.bending_length_mm, r.probe_length_mm),
        t_ck_ch=np.array(r.channel_position_mm),
        R_ck_ch=channel_rotation(np.array(r.channel_axis)),
    )


ETA_CONTACT_MM = {"model": -0.1, "images": -0.1}
"""eta_3 by perception mode when ``control.eta.contact_mm`` is null: Section V's value in both
(the contact hysteresis keeps the contact with it)."""
DWELL_STEPS = {"model": 30, "images": 0}
"""``control.contact_hysteresis.dwell_steps`` by perception mode when it is null: in the
kinematic simulation a periodic relief bounds the push that the controller's estimate does not
see (penetrable tissue, disturbed normal); through the images it costs contact on the twin's
rigid board and is left out (docs/interpretations.md, Contact and tissue)."""


PENETRATION_SETPOINT_MM: dict[str, float | None] = {"model": 0.05, "images": None}
"""``control.contact_hysteresis.penetration_setpoint_mm`` by perception mode when it is null: in
the kinematic simulation the B-scan's penetration is the geometry's; through the twin's images the
contact arc reads ~0.09 mm on a board the sheath only touches, so regulating it would lift the
probe off (docs/interpretations.md, Contact and tissue)."""


def hysteresis_settings(config: Config) -> HysteresisSettings:
    """The contact hysteresis of the config, dwell_steps by the perception mode where null."""
    h = config.control.contact_hysteresis
    mode = config.perception.mode
    dwell = DWELL_STEPS[mode] if h.dwell_steps is None else h.dwell_steps
    setpoint = (
        (
            PENETRATION_SETPOINT_MM[mode]
            if h.penetration_setpoint_mm is None
            else h.penetration_setpoint_mm
        )
        if h.regulate_penetration
        else None
    )
    return HysteresisSettings(
        enabled=h.enabled,
        release_mm=h.release_mm,
        dwell_steps=dwell,
        relief=h.relief,
        penetration_setpoint_mm=setpoint,
    )


def lens_step_bound_mm(config: Config) -> float | None:
    """The limit on the lens' motion along the tissue per step [mm] (None: no limit).

    Where ``control.lens_step_bound_mm`` is null: path.bscan_spacing_mm in images mode when the
    B-scans are to be closer than the path's points (sub-points), none otherwise: in model mode
    the lens follows its commands without the registration's jumps, and at the paper's one step
    per point a limit of b = the points' spacing leaves the lens behind its desired point
    (docs/interpretations.md, B-scan spacing).
    """
    c = config.control
    if not c.lens_step_bound:
        return None
    if c.lens_step_bound_mm is not None:
        return c.lens_step_bound_mm
    p = config.path
    sub_points = p.bscan_spacing_mm < p.spacing_mm
    return p.bscan_spacing_mm if config.perception.mode == "images" and sub_points else None


def eta_levels(config: Config) -> EtaLevels:
    """eta_1..3 of the config, eta_3 by the perception mode where it is null."""
    e = config.control.eta
    contact = ETA_CONTACT_MM[config.perception.mode] if e.contact_mm is None else e.contact_mm
    return EtaLevels(no_object_mm=e.no_object_mm, near_mm=e.near_mm, contact_mm=contact)


def build_scenario(config: Config) -> Scenario:
    """Turn a config into the objects of a scan; raises PathError for an unusable path."""
    camera = camera_from_config(config)
    model = model_from_config(config, camera)
    r = config.robot
    mapping = JointMapping(
        bending_tendon_offset_mm=r.bending_tendon_offset_mm,
        J_c=straight_jc(r.endoscope_bending_length_mm, r.endoscope_tendon_offset_mm),
    )
    plane = tissue_plane(config.scene.normal, config.scene.tissue_depth_mm)
    sheath = r.sheath_radius_mm
    if config.path.kind == "circle":
        surface = circle_path(plane, config.path.radius_mm, config.path.spacing_mm)
        axis = surface + sheath * plane.m
    else:
        axis = image_polyline_path(
            camera, plane.offset(sheath), config.path.image_points, config.path.spacing_mm
        )
        surface = axis - sheath * plane.m
    c = config.control
    dq_max = np.array(r.dq_max)
    controller = ControllerParams(
        weights=Weights(**c.weights.model_dump()),
        eta=eta_levels(config),
        horizon_steps=c.horizon_steps,
        visibility_rect_px=(
            c.visibility_rect_px[0],
            c.visibility_rect_px[1],
            c.visibility_rect_px[2],
            c.visibility_rect_px[3],
        ),
        limits=ActuatorLimits(
            q_min=np.array(r.q_min), q_max=np.array(r.q_max), dq_min=-dq_max, dq_max=dq_max
        ),
        contact_hysteresis=hysteresis_settings(config),
        normal_filter_gain=c.normal_filter_gain,
        lens_step_within_px=c.image_threshold_px,
        max_push_mm=c.max_push_mm,
        sheath_radius_mm=r.sheath_radius_mm,
    )
    s = c.solver
    return Scenario(
        config=config,
        camera=camera,
        model=model,
        mapping=mapping,
        plane=plane,
        path_surface_mm=surface,
        path_axis_mm=axis,
        controller=controller,
        thresholds=Thresholds(c.orientation_threshold, c.image_threshold_px, c.use_thresholds),
        osqp=OsqpSettings(s.eps_abs, s.eps_rel, s.max_iter, s.check_termination),
        tolerances=Tolerances(
            primal=s.primal_tol,
            dual=s.dual_tol,
            x_correction=s.x_correction_tol,
            active_slack=s.active_slack,
        ),
        q_initial=np.array(r.q_initial),
    )
