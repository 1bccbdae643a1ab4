"""The twin's sensors: endoscope frames and B-scans of a true state (split from simulator.py).

:class:`TwinSensors` is the part of :class:`~octscan.twin.simulator.TwinSimulator` that turns a
:class:`TruthSnapshot` into the protocol's ``EndoscopeFrame`` and ``BScan``; an unchanged frame
is not rendered again (:mod:`octscan.twin.sensor_cache`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from octscan.bridge import messages as msg
from octscan.config import Config
from octscan.control.contact_state import ContactState
from octscan.kinematics.camera import PinholeCamera
from octscan.kinematics.robot import ProbeKinematics, RobotModel
from octscan.scan.scenario import Scenario
from octscan.twin.endoscope_render import EndoscopeScene, RenderSettings, render_endoscope
from octscan.twin.oct_bscan import BScanSettings, synthesize_bscan
from octscan.twin.sensor_cache import EncodedFrame, LastValue, array_key, encode_image
from octscan.types import FloatArray

__all__ = ["TruthSnapshot", "TwinSensors", "bscan_settings", "encode_image", "render_settings"]


def bscan_settings(config: Config) -> BScanSettings:
    """The twin's B-scan layout, for the configured sheath and perception depth.

    Tissue is seen as far as ``oct.perception_depth_mm`` beyond the sheath, so that state II
    (near) is exactly "tissue in the image".
    """
    return BScanSettings(
        sheath_outer_radius_mm=config.robot.sheath_radius_mm,
        range_mm=config.oct.perception_depth_mm,
    )


def render_settings(config: Config) -> RenderSettings:
    """The renderer's settings from ``twin.render``."""
    r = config.twin.render
    base = RenderSettings(glints=r.glints, noise_sigma_dn=r.noise_sigma_dn)
    if r.occluded_marker >= 0 and r.occluded_fraction > 0:
        return dataclasses.replace(
            base, occluder_marker=r.occluded_marker, occluded_fraction=r.occluded_fraction
        )
    return base


@dataclass
class TruthSnapshot:
    """The true state at one instant (what GroundTruth carries)."""

    q_true: FloatArray
    probe: ProbeKinematics
    R_c0_oct: FloatArray
    camera_position_c0_mm: FloatArray
    gap_mm: float
    penetration_mm: float
    contact: ContactState
    marker_uv_px: FloatArray
    marker_visible_fraction: FloatArray = field(default_factory=lambda: np.ones(2))


class TwinSensors:
    """Endoscope frames and B-scans of the true state (a base of ``TwinSimulator``)."""

    config: Config
    scenario: Scenario
    true_camera: PinholeCamera
    true_model: RobotModel
    render_settings: RenderSettings
    render_rng: np.random.Generator
    oct_rng: np.random.Generator
    frame_seq: int
    last_visible: FloatArray
    _bscan_settings: BScanSettings
    _frame_memo: LastValue | None

    def endoscope_frame(self, t: TruthSnapshot) -> msg.EndoscopeFrame:
        """Render and encode the endoscope image of the true state ``t``.

        Reads only ``t`` and fixed parameters, so a render thread may call it outside the lock
        that guards the simulation; its random draws use their own generator.
        """
        r = self.config.twin.render
        seq = self.frame_seq + 1  # the sequence number this frame will be published with
        hidden = r.hide_marker >= 0 and r.hide_from_frame <= seq < r.hide_from_frame + r.hide_frames
        hidden_markers = (r.hide_marker,) if hidden else ()
        # The image is a function of these alone (the rest is fixed): at rest, encode it once.
        key = (*array_key(t.q_true[:3], t.camera_position_c0_mm), t.penetration_mm, hidden_markers)
        memo = self._frame_memo
        frame = memo.get(key) if memo is not None else None
        if frame is None:
            frame = self._render_frame(t, hidden_markers)
            if memo is not None:
                memo.put(key, frame)
        self.last_visible = frame.marker_visible_fraction.copy()
        c = self.config.camera
        return msg.EndoscopeFrame(
            encoding=self.config.twin.frame_encoding,
            width_px=frame.width_px,
            height_px=frame.height_px,
            fx_px=c.fx_px,
            fy_px=c.fy_px,
            cx_px=c.cx_px,
            cy_px=c.cy_px,
            distortion=np.zeros(5),
            data=frame.data,
        )

    def _render_frame(self, t: TruthSnapshot, hidden_markers: tuple[int, ...]) -> EncodedFrame:
        rendered = render_endoscope(
            EndoscopeScene(
                camera=self.true_camera,
                camera_position_c0_mm=t.camera_position_c0_mm,
                model=self.true_model,
                q_ins=t.q_true[:3],
                plane=self.scenario.plane,
                penetration_mm=t.penetration_mm,
                hidden_markers=hidden_markers,
            ),
            self.render_settings,
            self.render_rng,
        )
        image = rendered.image_bgr
        tw = self.config.twin
        return EncodedFrame(
            data=encode_image(image, tw.frame_encoding, tw.jpeg_quality),
            width_px=image.shape[1],
            height_px=image.shape[0],
            marker_visible_fraction=np.asarray(rendered.marker_visible_fraction, dtype=float),
        )

    def bscan(self, t: TruthSnapshot) -> msg.BScan:
        """Acquire the radial B-scan of the true state ``t`` (thread-safe like endoscope_frame)."""
        scan = synthesize_bscan(
            t.probe.t_c0_oct, t.R_c0_oct, self.scenario.plane, self._bscan_settings, self.oct_rng
        )
        polar = scan.polar
        s = self._bscan_settings
        encoding = self.config.twin.bscan_encoding
        return msg.BScan(
            encoding=encoding,
            a_lines=polar.shape[1],
            depth_samples=polar.shape[0],
            start_radius_mm=s.sheath_inner_radius_mm,
            depth_pixel_mm=s.depth_pixel_mm,
            data=encode_image(polar, encoding),
        )
