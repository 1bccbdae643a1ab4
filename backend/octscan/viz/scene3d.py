"""The viser 3D view of a scan: endoscope camera, instrument, tissue, paths and the live B-scan.

Everything is drawn in F_c0, the initial camera frame (Section III-A), in millimetres: one viser
scene unit is 1 mm. The whole of octscan computes in mm (``t_c0_oct``, ``point_ck``), so the
handles hold the very numbers the model gives and a test or a reader compares them without a
scale factor; viser's few metre-minded defaults (axis lengths, line thickness, frustum size,
clipping planes) are all set here explicitly. F_c0 is OpenCV's camera frame (x right, y down,
z along the optical axis), the convention viser uses for its cameras, so the viewer's up is -y.

What is drawn, by scene node:

- ``/camera`` the current camera F_ck at t_c0_ck = [q_x, q_y, 0] (it only translates, R_c0_ck
  = I), with its frustum ``/camera/frustum`` (fov and aspect from the intrinsics);
- ``/instrument/bending`` the straight shaft from the channel exit and the bending section (a
  polyline through ``RobotModel.point_ck`` for sigma in [0, s]), ``/instrument/probe`` the straight
  probe from the section's tip to the lens (sigma = s + probe length), both plus t_c0_ck;
- ``/lens`` the imaging frame F_OCT at the lens, ``RobotModel.frame_ck`` there: its z axis (blue)
  is the probe direction n;
- ``/bscan`` the live B-scan, a textured square in the imaging plane (through the lens,
  orthogonal to n) centred on the lens, as the probe sees it (``polar_to_cartesian``: seen along
  n, x of F_OCT right, y down), its half side the radius of the image's last row;
- ``/tissue`` the tissue plane (a large quad) and ``/board`` the ChArUco board printed on it,
  both see-through: the half of the B-scan disc that images the tissue lies under the surface;
- ``/desired`` the desired 3D path, ``/target`` its current point k, ``/travelled`` the lens's
  travelled path (a growing polyline).

The control loop never waits on this view (docs, habit 8): it hands :class:`SceneState` snapshots
to a :class:`SceneUpdater`, whose thread applies the newest at a bounded rate and drops the rest.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading

import cv2
import numpy as np
import numpy.typing as npt
import viser
import viser.transforms as vtf

from octscan.kinematics.robot import RobotModel
from octscan.types import FloatArray
from octscan.world.oct_display import polar_to_cartesian
from octscan.world.oct_settings import BScanSettings
from octscan.world.scene import TissuePlane, plane_anchor_c0_mm
from octscan.world.tissue_board import BoardSpec, board_pose_c0

_log = logging.getLogger(__name__)

U8Array = npt.NDArray[np.uint8]

INSTRUMENT_DIAMETER_MM = 3.5
"""Diameter of the bending instrument (Section II-A): the drawn thickness of its shaft and arc."""
ARC_SAMPLES = 24
"""Points along the bending section; its constant curvature is smooth at this count."""
TISSUE_EXTENT_MM = 300.0
"""Side of the tissue quad, centred where the optical axis of F_c0 meets the plane."""
TISSUE_OPACITY = 0.7
"""The tissue and its board are see-through: half of the B-scan disc, the part that images the
tissue, lies under the surface (n is parallel to it, Section II-B) and must stay visible."""
BOARD_LIFT_MM = 0.05
"""The board quad is raised this much along m so that it does not z-fight with the tissue."""
BOARD_TEXELS_PER_MM = 6.0
"""Resolution of the board texture (a 7.5 mm marker square gets 45 texels)."""
BSCAN_JPEG_QUALITY = 85
"""Speckle survives it; 256 x 256 px encode in about 0.25 ms, some 50 kB."""
MAX_TRAVELLED_POINTS = 2000
"""Longer travelled paths are thinned (every j-th point, the last kept) before they are sent."""

_COLOR_BENDING = (235, 150, 40)
_COLOR_PROBE = (90, 170, 255)
_COLOR_TISSUE = (240, 200, 190)
_COLOR_DESIRED = (40, 200, 90)
_COLOR_TRAVELLED = (230, 40, 200)
_COLOR_TARGET = (250, 230, 40)
_COLOR_CAMERA = (40, 40, 40)


# --------------------------------------------------------------------------------------------
# Input validation (raise ValueError naming the field; never assert).


def _float_array(name: str, value: object, shape: tuple[int | None, ...]) -> FloatArray:
    """``value`` as a finite float64 array of ``shape`` (None: any length), else ValueError."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be an array of numbers") from exc
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        wanted = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: must have shape {wanted}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    return arr


@dataclasses.dataclass(frozen=True)
class SceneState:
    """One snapshot of the scan, what the loop publishes; validated on construction.

    Arrays are read later, on the view's thread, and not copied: do not write into them after
    publishing (views of rows already written, ``history[:n]``, are fine).
    """

    q_ins: FloatArray
    """Instrument configuration [alpha_rad, beta_rad, d_mm] (3,)."""
    camera_position_c0_mm: FloatArray
    """t_c0_ck = [q_x, q_y, 0]: the current camera in F_c0 [mm] (3,)."""
    desired_path_c0_mm: FloatArray | None = None
    """Desired lens positions (K, 3) [mm], F_c0; None: hidden."""
    travelled_c0_mm: FloatArray | None = None
    """Lens positions so far (N, 3) [mm], F_c0; None: hidden."""
    bscan_polar: U8Array | None = None
    """Latest radial B-scan, uint8 (depth_samples, a_lines) (Section VI-B); None: keep the last."""
    k: int | None = None
    """Index of the current desired point in ``desired_path_c0_mm``; None: no target shown."""

    def __post_init__(self) -> None:
        shapes: dict[str, tuple[int | None, ...]] = {
            "q_ins": (3,),
            "camera_position_c0_mm": (3,),
            "desired_path_c0_mm": (None, 3),
            "travelled_c0_mm": (None, 3),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is None and len(shape) == 2:  # the paths are optional
                continue
            object.__setattr__(self, name, _float_array(name, value, shape))
        if self.desired_path_c0_mm is not None and len(self.desired_path_c0_mm) == 0:
            raise ValueError("desired_path_c0_mm: must hold at least one point (or be None)")
        if self.bscan_polar is not None:
            b = self.bscan_polar
            if not (isinstance(b, np.ndarray) and b.dtype == np.uint8 and b.ndim == 2):
                raise ValueError("bscan_polar: must be a 2D uint8 array (depth_samples, a_lines)")
        if self.k is not None:
            if isinstance(self.k, bool) or not isinstance(self.k, int | np.integer):
                raise ValueError(f"k: must be an integer, got {self.k!r}")
            if self.desired_path_c0_mm is None:
                raise ValueError("k: needs desired_path_c0_mm")
            if not 0 <= self.k < len(self.desired_path_c0_mm):
                raise ValueError(
                    f"k: must lie in [0, {len(self.desired_path_c0_mm)}), got {self.k}"
                )

    @classmethod
    def from_q(
        cls,
        q: FloatArray,
        desired_path_c0_mm: FloatArray | None = None,
        travelled_c0_mm: FloatArray | None = None,
        bscan_polar: U8Array | None = None,
        k: int | None = None,
    ) -> SceneState:
        """The snapshot of configuration q = [alpha, beta, d, q_x, q_y] (5,) (Section II-B)."""
        q_arr = _float_array("q", q, (5,))
        return cls(
            q_ins=q_arr[:3],
            camera_position_c0_mm=np.array([q_arr[3], q_arr[4], 0.0]),
            desired_path_c0_mm=desired_path_c0_mm,
            travelled_c0_mm=travelled_c0_mm,
            bscan_polar=bscan_polar,
            k=k,
        )


# --------------------------------------------------------------------------------------------
# Geometry (pure).


def instrument_polylines_ck(model: RobotModel, q_ins: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The instrument in F_ck: (shaft + bending section (ARC_SAMPLES + 1, 3), probe (2, 3)) [mm].

    The first polyline runs from the channel exit t_ck_ch straight to the base of the section
    (sigma = 0, after the shaft length d) and along the arc to its tip (sigma = s); the probe
    runs from there to the lens (sigma = s + probe length), its last point t_ck_oct.
    """
    s_mm = model.instrument.bending_length_mm
    arc = [model.point_ck(q_ins, float(sig))[0] for sig in np.linspace(0.0, s_mm, ARC_SAMPLES)]
    lens = model.point_ck(q_ins, model.instrument.lens_sigma_mm)[0]
    bending = np.vstack([np.asarray(model.t_ck_ch, dtype=float)[None, :], np.array(arc)])
    return bending, np.vstack([arc[-1], lens])


def polyline_segments(points: FloatArray) -> npt.NDArray[np.float32]:
    """Consecutive pairs of a polyline (N, 3) as viser's segments (N - 1, 2, 3), float32.

    float32 is what viser sends (a few micrometres at 100 mm, far below a pixel).
    """
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


def thin_polyline(points: FloatArray, max_points: int) -> FloatArray:
    """Every j-th point of a long polyline so that at most ``max_points`` remain, last kept."""
    if len(points) <= max_points:
        return points
    step = math.ceil(len(points) / (max_points - 1))
    return np.vstack([points[::step], points[-1:]])


def bscan_half_side_mm(settings: BScanSettings) -> float:
    """Half side of the B-scan square [mm]: the radius of its last row (``polar_to_cartesian``).

    r_in + display depth = r_in + (depth_samples - 1) * depth_pixel_mm, the sheath's inner
    radius plus the sheath, the marker sleeve and the perception range.
    """
    return settings.sheath_inner_radius_mm + settings.display_depth_mm


def bscan_texture_rgb(polar: U8Array, settings: BScanSettings, size_px: int) -> U8Array:
    """The B-scan as the probe sees it (``polar_to_cartesian``), grey as RGB (size, size, 3).

    Opaque, corners black (beyond the last row), sent as JPEG: a transparent disc would need
    PNG (about 9 times the encoding time and 4 times the bytes for a speckled image) and, in
    three.js, its transparent corners still write depth and punch holes in the tissue and board
    drawn after them.
    """
    grey = polar_to_cartesian(polar, settings, size_px)
    return np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB), dtype=np.uint8)


def board_texture_rgb(board: BoardSpec, texels_per_mm: float) -> tuple[U8Array, float, float]:
    """The printed board with its white quiet zone of half a square, as the twin prints it.

    Returns (image (H, W, 3), width_mm, height_mm) of the printed sheet; image column j runs
    along the board's x, row i along its y (OpenCV's ``generateImage`` layout).
    """
    width_mm, height_mm = board.size_mm
    margin_mm = 0.5 * board.square_mm
    w_px = int(round(width_mm * texels_per_mm))
    h_px = int(round(height_mm * texels_per_mm))
    m_px = int(round(margin_mm * texels_per_mm))
    img = board.charuco_board().generateImage((w_px, h_px), marginSize=0, borderBits=1)
    sheet = np.pad(np.asarray(img, np.uint8), m_px, constant_values=255)
    return (
        np.repeat(sheet[..., None], 3, axis=2),
        width_mm + 2 * m_px / texels_per_mm,
        height_mm + 2 * m_px / texels_per_mm,
    )


def frustum_scale(fov_rad: float, aspect: float, depth_mm: float) -> float:
    """The viser ``scale`` that makes a frustum ``depth_mm`` deep.

    viser's client normalizes the frustum to unit volume-ish size: with y = tan(fov / 2) and
    x = aspect y it divides x, y and a depth of 1 by cbrt(x y / 3), then multiplies by scale.
    """
    y = math.tan(fov_rad / 2.0)
    return depth_mm * (aspect * y * y / 3.0) ** (1.0 / 3.0)


def quad_mesh(
    centre: FloatArray, u: FloatArray, v: FloatArray, half_mm: float
) -> tuple[FloatArray, npt.NDArray[np.uint32]]:
    """Vertices (4, 3) and faces (2, 3) of the square centre ± half u ± half v."""
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    verts = np.array([centre + half_mm * (a * u + b * v) for a, b in corners])
    return verts, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def wxyz_of(R: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3), viser's convention."""
    return np.asarray(vtf.SO3.from_matrix(R).wxyz, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# The viser scene.


class Scene3D:
    """A viser server showing one scan in F_c0 [mm]; :meth:`update` moves it to a snapshot.

    The handles are kept as attributes (``camera``, ``bending``, ``probe``, ``lens``, ``bscan``,
    ``desired``, ``target``, ``travelled``, ``tissue``, ``board``) so that tests and callers read
    back what was sent. viser sends a property only when it changed; :meth:`update` also skips
    the work behind unchanged inputs (same q_ins and camera, same path arrays, same B-scan
    object), so a steady scene costs little.
    """

    def __init__(
        self,
        model: RobotModel,
        plane: TissuePlane,
        host: str = "127.0.0.1",
        port: int = 8080,
        board: BoardSpec | None = None,
        bscan_settings: BScanSettings | None = None,
        bscan_size_px: int = 256,
        frustum_depth_mm: float = 20.0,
        verbose: bool = False,
    ) -> None:
        """Start the server on host:port and build the static scene; the rest comes with updates.

        ``port`` 0 lets the OS choose (read :attr:`url`). A port in use raises OSError rather
        than viser's silent move to the next free one: a viewer must be where it was asked to be.
        ``board`` None draws no board; ``bscan_settings`` (default :class:`BScanSettings`) give
        the B-scan's layout and so its size in the scene.
        """
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise ValueError(f"port: must be an integer in [0, 65535], got {port!r}")
        if not isinstance(bscan_size_px, int) or bscan_size_px < 16:
            raise ValueError(f"bscan_size_px: must be an integer >= 16, got {bscan_size_px!r}")
        if not (math.isfinite(frustum_depth_mm) and frustum_depth_mm > 0):
            raise ValueError(f"frustum_depth_mm: must be positive, got {frustum_depth_mm!r}")
        m = _float_array("plane.m", plane.m, (3,))
        if abs(float(np.linalg.norm(m)) - 1.0) > 1e-6:
            raise ValueError("plane.m: must be a unit vector")
        self.model = model
        self.plane = plane
        self.bscan_settings = bscan_settings if bscan_settings is not None else BScanSettings()
        self.bscan_size_px = bscan_size_px
        self._server = viser.ViserServer(host=host, port=port, verbose=verbose)
        if port != 0 and self._server.get_port() != port:
            bound = self._server.get_port()
            self._server.stop()
            raise OSError(f"port {port} on {host} is in use (viser would have moved to {bound})")
        # No share URL, whoever asks: viser would open a tunnel to its public share service on
        # any client's request (the web process's proxy drops those requests too).
        sockets = self._server._websock_server
        for message in (viser._messages.ShareUrlRequest, viser._messages.ShareUrlDisconnect):
            sockets.unregister_handler(message)
        self._closed = False
        self._lock = threading.Lock()
        self._last_pose: tuple[bytes, bytes] | None = None
        self._last_desired: FloatArray | None = None
        self._last_travelled_key: tuple[int, bytes] | None = None
        self._last_polar: U8Array | None = None
        self._build(board, frustum_depth_mm)

    # ---- construction ------------------------------------------------------------------------

    def _build(self, board: BoardSpec | None, frustum_depth_mm: float) -> None:
        scene = self._server.scene
        scene.set_up_direction("-y")  # F_c0's y points down the image
        cam = self._server.initial_camera
        anchor = plane_anchor_c0_mm(self.plane)
        # Above and to the right of the endoscope, looking past it at the instrument over the
        # tissue; scaled by the tissue's depth on the optical axis (90 mm by default).
        depth_mm = float(anchor[2])
        cam.position = (0.5 * depth_mm, -0.6 * depth_mm, -0.15 * depth_mm)
        cam.look_at = (-0.055 * depth_mm, 0.0, 0.72 * depth_mm)
        cam.up = (0.0, -1.0, 0.0)
        cam.near = 1.0
        cam.far = 5000.0

        scene.add_frame("/c0", axes_length=8.0, axes_radius=0.4)
        self.camera = scene.add_frame("/camera", axes_length=10.0, axes_radius=0.5)
        c = self.model.camera
        fov_rad = 2.0 * math.atan2(c.height_px / 2.0, c.fy_px)
        aspect = (c.width_px / c.fx_px) / (c.height_px / c.fy_px)
        self.frustum = scene.add_camera_frustum(
            "/camera/frustum",
            fov=fov_rad,
            aspect=aspect,
            scale=frustum_scale(fov_rad, aspect, frustum_depth_mm),
            thickness=0.4,
            color=_COLOR_CAMERA,
        )
        # The endoscope's own light, at the camera (no fall-off: mm would need a huge intensity).
        scene.add_light_point("/camera/light", intensity=1.5, decay=0.0)

        empty = np.zeros((1, 2, 3))
        self.bending = scene.add_line_segments(
            "/instrument/bending", empty, _COLOR_BENDING, thickness=INSTRUMENT_DIAMETER_MM
        )
        probe_d = 2.0 * self.bscan_settings.sheath_outer_radius_mm
        self.probe = scene.add_line_segments(
            "/instrument/probe", empty, _COLOR_PROBE, thickness=probe_d
        )
        self.lens = scene.add_frame("/lens", axes_length=6.0, axes_radius=0.2, origin_radius=0.2)
        half = bscan_half_side_mm(self.bscan_settings)
        self.bscan = scene.add_image(
            "/bscan",
            np.zeros((self.bscan_size_px, self.bscan_size_px, 3), np.uint8),
            render_width=2.0 * half,
            render_height=2.0 * half,
            format="jpeg",
            jpeg_quality=BSCAN_JPEG_QUALITY,
            cast_shadow=False,
            receive_shadow=False,
            visible=False,
        )

        u, v = self.plane.in_plane_axes()
        verts, faces = quad_mesh(anchor, u, v, TISSUE_EXTENT_MM / 2.0)
        self.tissue = scene.add_mesh_simple(
            "/tissue",
            verts,
            faces,
            color=_COLOR_TISSUE,
            side="double",
            opacity=TISSUE_OPACITY,
            receive_shadow=False,
        )
        self.board: viser.ImageHandle | None = None
        if board is not None:
            R_c0_board, t_c0_board = board_pose_c0(board, self.plane)
            rgb, w_mm, h_mm = board_texture_rgb(board, BOARD_TEXELS_PER_MM)
            alpha = np.full(rgb.shape[:2] + (1,), round(255 * TISSUE_OPACITY), np.uint8)
            image = np.concatenate([rgb, alpha], axis=2)
            width, height = board.size_mm
            centre = t_c0_board + R_c0_board @ np.array([width / 2.0, height / 2.0, 0.0])
            self.board = scene.add_image(
                "/board",
                image,
                render_width=w_mm,
                render_height=h_mm,
                format="png",
                cast_shadow=False,
                receive_shadow=False,
                position=centre + BOARD_LIFT_MM * self.plane.m,
                wxyz=wxyz_of(R_c0_board),
            )

        # The paths are abstract lines, not bodies: a fixed width on screen keeps them legible
        # both from afar and next to the lens. The instrument keeps its true diameter.
        self.desired = scene.add_line_segments(
            "/desired",
            empty,
            _COLOR_DESIRED,
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self.target = scene.add_icosphere("/target", radius=1.2, color=_COLOR_TARGET, visible=False)
        self.travelled = scene.add_line_segments(
            "/travelled",
            empty,
            _COLOR_TRAVELLED,
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )

    # ---- updates -------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The client page, e.g. ``http://127.0.0.1:8080``."""
        return f"http://{self._server.get_host()}:{self._server.get_port()}"

    def viewers(self) -> int:
        """How many clients have the scene open (a :class:`SceneUpdater` waits for one)."""
        return len(self._server.get_clients())

    @property
    def server(self) -> viser.ViserServer:
        """The underlying viser server (for a GUI panel or a client's render)."""
        return self._server

    def check(self, state: SceneState) -> None:
        """Raise ValueError if ``state`` does not fit this scene (the B-scan's layout)."""
        if state.bscan_polar is not None:
            s = self.bscan_settings
            want = (s.depth_samples, s.a_lines)
            if state.bscan_polar.shape != want:
                raise ValueError(
                    f"bscan_polar: must have shape {want} (the scene's BScanSettings), "
                    f"got {state.bscan_polar.shape}"
                )

    def update(self, state: SceneState) -> None:
        """Show ``state``; cheap when little changed. Thread-safe (one update at a time).

        Raises:
            TypeError: ``state`` is not a SceneState.
            ValueError: ``state`` does not fit the scene (see :meth:`check`).
            RuntimeError: the scene is closed.
        """
        if not isinstance(state, SceneState):
            raise TypeError(f"state: must be a SceneState, got {type(state).__name__}")
        self.check(state)
        with self._lock:
            if self._closed:
                raise RuntimeError("the 3D scene is closed")
            # One atomic batch: the client applies the pose, the instrument and the B-scan
            # together, so the B-scan never shows at the previous lens position.
            with self._server.atomic():
                self._update_pose(state)
                self._update_bscan(state)
                self._update_paths(state)

    def _update_pose(self, state: SceneState) -> None:
        key = (state.q_ins.tobytes(), state.camera_position_c0_mm.tobytes())
        if key == self._last_pose:
            return
        self._last_pose = key
        t_c0_ck = state.camera_position_c0_mm
        self.camera.position = t_c0_ck
        bending_ck, probe_ck = instrument_polylines_ck(self.model, state.q_ins)
        self.bending.points = polyline_segments(bending_ck + t_c0_ck)
        self.probe.points = polyline_segments(probe_ck + t_c0_ck)
        # t_c0_oct = t_ck_oct + t_c0_ck and R_c0_oct = R_ck_oct (Section III-B).
        t_c0_oct = probe_ck[-1] + t_c0_ck
        wxyz = wxyz_of(self.model.frame_ck(state.q_ins, self.model.instrument.lens_sigma_mm))
        self.lens.position = t_c0_oct
        self.lens.wxyz = wxyz
        # viser's image lies in its local x-y plane, columns along x and rows along y, seen
        # along +z like an OpenCV camera: F_OCT's pose puts it in the imaging plane (normal n)
        # the right way round for polar_to_cartesian's view along n.
        self.bscan.position = t_c0_oct
        self.bscan.wxyz = wxyz

    def _update_bscan(self, state: SceneState) -> None:
        polar = state.bscan_polar
        if polar is None or polar is self._last_polar:
            return
        self._last_polar = polar
        self.bscan.image = bscan_texture_rgb(polar, self.bscan_settings, self.bscan_size_px)
        self.bscan.visible = True

    def _update_paths(self, state: SceneState) -> None:
        desired = state.desired_path_c0_mm
        if desired is None:
            self.desired.visible = False
            self.target.visible = False
        else:
            if desired is not self._last_desired:
                self._last_desired = desired
                pts = desired if len(desired) > 1 else np.vstack([desired, desired])
                self.desired.points = polyline_segments(pts)
            self.desired.visible = True
            if state.k is None:
                self.target.visible = False
            else:
                self.target.position = desired[state.k]
                self.target.visible = True

        travelled = state.travelled_c0_mm
        if travelled is None or len(travelled) < 2:
            self.travelled.visible = False
            return
        key = (len(travelled), travelled[-1].tobytes())
        if key != self._last_travelled_key:
            self._last_travelled_key = key
            self.travelled.points = polyline_segments(
                thin_polyline(travelled, MAX_TRAVELLED_POINTS)
            )
        self.travelled.visible = True

    # ---- lifetime ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the server (its port is free again); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()

    def __enter__(self) -> Scene3D:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# The updater moved to its own module; its old import path still works.
from octscan.viz.scene_updater import SceneSink, SceneUpdater  # noqa: E402

__all__ = [
    "SceneSink",
    "Scene3D",
    "SceneState",
    "SceneUpdater",
    "bscan_half_side_mm",
    "instrument_polylines_ck",
]
