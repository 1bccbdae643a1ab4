"""The path check's margin: its dry run's true robot is the model with the configured errors.

The scan runs on a robot whose kinematics differ from the controller's model by the model errors
of the config (:func:`octscan.world.model_errors.model_errors`: ``sim.*``, the twin's
:data:`~octscan.world.model_errors.TWIN_MODEL_ERRORS` in ``perception.mode: images``). A point
whose ideal configuration q* lies within what those errors cost of a joint range, or whose
probe image lies within what they move it of the visibility rectangle, is reached on the model
and not on the robot, or the other way round (a J_c scale above 1 moves the true camera
further than the model's range). Rather than tightening each range by a bound on that cost (which
is signed: the twin's J_c scale of 1.15 gives the true camera 4.5 mm *more* reach at q_x = 30 mm,
and a symmetric margin would call those points unreachable), the dry run puts the controller on
a true robot carrying the errors themselves, with the same formulas the twin uses:

- backlash: the bending and both endoscope tendons through a dead band of the configured width
  (:class:`~octscan.world.disturbance.Backlash`), so a commanded reversal loses half of it;
- J_c: the true camera moves by s R_z(theta) J_c dq_m (``jc_scale_error``,
  ``jc_rotation_error_deg``), while the commanded q_x, q_y stay in the model's range;
- lengths: the true bending section and probe are longer by the configured errors;
- intrinsics: the true camera's focal lengths and principal point, through which the probe and
  the desired points are seen (the drawn pixels back-projected through the true camera from its
  true start, as the images mode does for its metrics).

docs/console.md (the path check) derives what each error costs in joint range and pixels.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from octscan.kinematics.instrument import InstrumentGeometry
from octscan.kinematics.robot import RobotModel
from octscan.scan.image_sensing import back_project_from
from octscan.scan.scenario import Scenario
from octscan.types import FloatArray
from octscan.world.model_errors import ModelErrors, true_camera_of
from octscan.world.true_robot import rotated_scaled_jc


def true_model_of(model: RobotModel, errors: ModelErrors) -> RobotModel:
    """The robot ``model`` with the true lengths and camera (as the twin's true model)."""
    nominal = model.instrument
    return replace(
        model,
        camera=true_camera_of(model.camera, errors),
        instrument=InstrumentGeometry(
            nominal.bending_length_mm + errors.bending_length_error_mm,
            nominal.probe_length_mm + errors.probe_length_error_mm,
        ),
    )


def true_start_camera_mm(scenario: Scenario, errors: ModelErrors) -> FloatArray:
    """Where the true camera is at ``q_initial`` [mm] (3,): J_c's errors move it."""
    m = scenario.mapping
    x = m.to_joints(scenario.q_initial)
    true_jc = rotated_scaled_jc(m.J_c, errors.jc_scale_error, errors.jc_rotation_error_deg)
    t = true_jc @ x[3:5]
    return np.array([t[0], t[1], 0.0])


def true_path_mm(scenario: Scenario, errors: ModelErrors) -> FloatArray:
    """The path the surgeon meant (K, 3): the drawn pixels through the true camera.

    The pixels are where the calibrated camera at ``q_initial`` sees the scan's desired points;
    they are back-projected through the true camera from its true position onto the lens-axis
    plane (:class:`~octscan.scan.image_sensing.ImageSensing` measures its metrics against the
    same path). Without errors it is the scan's own path.
    """
    q0 = scenario.q_initial
    camera0 = np.array([q0[3], q0[4], 0.0])
    drawn = np.array([scenario.camera.project(p - camera0) for p in scenario.path_axis_mm])
    plane = scenario.plane.offset(scenario.config.robot.sheath_radius_mm)
    return back_project_from(
        true_camera_of(scenario.camera, errors),
        true_start_camera_mm(scenario, errors),
        plane,
        drawn,
    )


def plant_scenario(scenario: Scenario, errors: ModelErrors) -> Scenario:
    """``scenario`` as the dry run's true robot sees it: its true model and camera.

    The backlash and J_c errors are the config's ``sim.*`` keys, which the in-process
    :class:`~octscan.scan.kinematic_sim.KinematicSim` applies itself.
    """
    true_model = true_model_of(scenario.model, errors)
    return replace(scenario, model=true_model, camera=true_model.camera)
