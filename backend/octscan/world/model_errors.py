"""The true robot's model errors: what the twin's robot and camera are, against the model.

:func:`true_camera` is the camera as it really is (the calibrated one with the intrinsic errors):
the twin renders through it and the images mode measures its metrics through it.

Each error is a ``sim.*`` key; left at ``null`` it takes the default of the perception mode:
none in ``perception.mode: model`` (the core's loop of Section V, Table I), the twin's
:data:`TWIN_MODEL_ERRORS` in ``perception.mode: images`` (Section VI: the loop must then cope with
backlash and a mis-calibrated instrument, as on the real robot). A number set explicitly wins in
either mode.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from octscan.config import Config
from octscan.kinematics.camera import PinholeCamera


@dataclass(frozen=True)
class ModelErrors:
    """True minus model (lengths), true over model (scales), or the true dead band."""

    backlash_bending_tendon_mm: float = 0.0
    backlash_endoscope_tendon_mm: float = 0.0
    jc_scale_error: float = 1.0
    jc_rotation_error_deg: float = 0.0
    bending_length_error_mm: float = 0.0
    probe_length_error_mm: float = 0.0
    focal_error_ratio: float = 1.0
    principal_point_error_px: tuple[float, float] = (0.0, 0.0)


NO_MODEL_ERRORS = ModelErrors()
"""perception.mode model: the true robot is the model."""

TWIN_MODEL_ERRORS = ModelErrors(
    backlash_bending_tendon_mm=0.05,  # 2.4 deg of bending lost at each reversal (1.2 mm offset)
    backlash_endoscope_tendon_mm=0.02,
    jc_scale_error=1.15,
    jc_rotation_error_deg=5.0,
    bending_length_error_mm=0.5,  # 2.7 % of the 18.5 mm section
    probe_length_error_mm=0.5,  # 2 % of the 25 mm probe
)
"""perception.mode images: backlash, length and J_c errors on; the camera calibrated exactly."""


def model_errors(config: Config) -> ModelErrors:
    """The errors a scan runs with: each ``sim.*`` value, or the mode's default where null."""
    base = TWIN_MODEL_ERRORS if config.perception.mode == "images" else NO_MODEL_ERRORS
    values = {}
    for f in fields(ModelErrors):
        given = getattr(config.sim, f.name)
        values[f.name] = getattr(base, f.name) if given is None else given
    pp = values["principal_point_error_px"]
    values["principal_point_error_px"] = (float(pp[0]), float(pp[1]))
    return ModelErrors(**values)


def true_camera(config: Config) -> PinholeCamera:
    """The camera as it really is: the calibrated one with the configured intrinsic errors."""
    c = config.camera
    calibrated = PinholeCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width_px, c.height_px)
    return true_camera_of(calibrated, model_errors(config))


def true_camera_of(camera: PinholeCamera, errors: ModelErrors) -> PinholeCamera:
    """The calibrated ``camera`` with the intrinsic errors of ``errors``."""
    return PinholeCamera(
        camera.fx_px * errors.focal_error_ratio,
        camera.fy_px * errors.focal_error_ratio,
        camera.cx_px + errors.principal_point_error_px[0],
        camera.cy_px + errors.principal_point_error_px[1],
        camera.width_px,
        camera.height_px,
    )
