"""A scan's path as the service receives it: pixels of the current endoscope frame, or a preset.

The surgeon draws on the frame the camera shows now, from wherever it is: the pixels are
back-projected through the calibrated camera at its current position (the motors' q_x, q_y)
onto the tissue's lens-axis plane (the configured tissue raised by the sheath radius), resampled
every ``path.spacing_mm`` along the tissue, and become the scan's desired points in F_c0. The
scan's :class:`~octscan.scan.scenario.Scenario` is the service's with that path, the current
configuration as its start, and the request's visibility rectangle.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from octscan.errors import ConfigError, PerceptionError
from octscan.scan.image_sensing import back_project_from
from octscan.scan.scenario import Scenario
from octscan.types import FloatArray
from octscan.world.scene import image_polyline_path, resample_polyline

PRESETS = ("circle", "polyline")
"""circle: the paper's 30 mm circle (Section V) as the current camera sees it; polyline: a
three-point path across the board."""
_PRESET_POLYLINE_PX = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


class PathRequestError(ConfigError):
    """A path the service cannot scan: the message names the point and the problem."""

    def __init__(self, message: str) -> None:
        super().__init__("path", message)


@dataclass(frozen=True)
class ScanPath:
    """The path of one scan."""

    image_points_px: FloatArray
    """(N, 2) as given, in pixels of the frame at ``q_drawing``."""
    drawn_px: FloatArray
    """(K, 2) the resampled desired points in that frame."""
    axis_c0_mm: FloatArray
    """(K, 3) the desired lens positions in F_c0."""
    q_drawing: FloatArray
    """The configuration (5,) the path was drawn at."""
    visibility_rect_px: tuple[float, float, float, float]

    def to_json(self) -> dict[str, list[float] | list[list[float]]]:
        """The path as JSON (it travels from the web process to the controller)."""
        return {
            "image_points_px": self.image_points_px.tolist(),
            "drawn_px": self.drawn_px.tolist(),
            "axis_c0_mm": self.axis_c0_mm.tolist(),
            "q_drawing": self.q_drawing.tolist(),
            "visibility_rect_px": [float(v) for v in self.visibility_rect_px],
        }

    @classmethod
    def from_json(cls, data: dict[str, object]) -> ScanPath:
        """The path of :meth:`to_json` (PathRequestError if it is not one)."""
        try:
            image = np.asarray(data["image_points_px"], dtype=float).reshape(-1, 2)
            drawn = np.asarray(data["drawn_px"], dtype=float).reshape(-1, 2)
            axis = np.asarray(data["axis_c0_mm"], dtype=float).reshape(-1, 3)
            q = np.asarray(data["q_drawing"], dtype=float).reshape(5)
            rect = np.asarray(data["visibility_rect_px"], dtype=float).reshape(4)
        except (KeyError, TypeError, ValueError) as exc:
            raise PathRequestError(f"not a scan path: {exc}") from exc
        if len(axis) == 0 or len(axis) != len(drawn):
            raise PathRequestError(f"{len(axis)} desired points for {len(drawn)} drawn points")
        finite = all(np.isfinite(a).all() for a in (image, drawn, axis, q, rect))
        if not finite:
            raise PathRequestError("a path's numbers must be finite")
        r = [float(v) for v in rect]
        return cls(image, drawn, axis, q, (r[0], r[1], r[2], r[3]))


def preset_points(base: Scenario, name: str, q_now: FloatArray) -> FloatArray:
    """The pixels of a preset in the current frame."""
    if name == "circle":
        camera = np.array([q_now[3], q_now[4], 0.0])
        return np.array([base.camera.project(p - camera) for p in base.path_axis_mm])
    if name == "polyline":
        return np.array(_PRESET_POLYLINE_PX)
    raise PathRequestError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")


def build_path(
    base: Scenario,
    image_points_px: FloatArray | list[list[float]],
    q_drawing: FloatArray,
    visibility_rect_px: tuple[float, float, float, float] | list[float] | None = None,
) -> ScanPath:
    """Check and turn drawn pixels into a scan path; PathRequestError names what is wrong."""
    cam = base.camera
    pts = np.asarray(image_points_px, dtype=float)
    if pts.size == 0:
        raise PathRequestError("image_points is empty: draw at least one point")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise PathRequestError(f"image_points must be [[u, v], ...], got shape {pts.shape}")
    finite = np.isfinite(pts).all(axis=1)
    inside = ((pts[:, 0] >= 0) & (pts[:, 0] <= cam.width_px - 1)
              & (pts[:, 1] >= 0) & (pts[:, 1] <= cam.height_px - 1))  # fmt: skip
    bad = np.flatnonzero(~finite | ~inside)
    if len(bad):  # the first bad point, as a loop over them would name it
        i = int(bad[0])
        u, v = pts[i]
        if not finite[i]:
            raise PathRequestError(f"image_points[{i}] is not finite")
        raise PathRequestError(
            f"image_points[{i}] = ({u:g}, {v:g}) is outside the "
            f"{cam.width_px}x{cam.height_px} frame"
        )
    rect = tuple(base.controller.visibility_rect_px if visibility_rect_px is None
                 else (float(x) for x in visibility_rect_px))  # fmt: skip
    if len(rect) != 4 or not all(np.isfinite(rect)):
        raise PathRequestError("visibility_rect_px must be 4 finite numbers")
    u0, v0, u1, v1 = rect
    if not (0 <= u0 < u1 <= cam.width_px - 1 and 0 <= v0 < v1 <= cam.height_px - 1):
        raise PathRequestError(
            f"visibility_rect_px {list(rect)} must satisfy 0 <= u_min < u_max <= "
            f"{cam.width_px - 1} and 0 <= v_min < v_max <= {cam.height_px - 1}"
        )
    q = np.asarray(q_drawing, dtype=float)
    camera = np.array([q[3], q[4], 0.0])
    plane = base.plane.offset(base.config.robot.sheath_radius_mm)
    try:
        if np.allclose(camera, 0.0):
            axis = image_polyline_path(cam, plane, pts.tolist(), base.config.path.spacing_mm)
        else:
            axis = resample_polyline(
                back_project_from(cam, camera, plane, pts), base.config.path.spacing_mm
            )
    except (PerceptionError, ConfigError) as exc:
        raise PathRequestError(str(exc)) from exc
    drawn = np.array([cam.project(p - camera) for p in axis])
    return ScanPath(pts, drawn, axis, q.copy(), (u0, v0, u1, v1))


def scan_scenario(base: Scenario, path: ScanPath) -> Scenario:
    """The service's scenario with this scan's path, start and visibility rectangle."""
    sheath = base.config.robot.sheath_radius_mm
    controller = replace(base.controller, visibility_rect_px=path.visibility_rect_px)
    return replace(
        base,
        path_axis_mm=path.axis_c0_mm,
        path_surface_mm=path.axis_c0_mm - sheath * base.plane.m,
        q_initial=path.q_drawing.copy(),
        controller=controller,
    )
