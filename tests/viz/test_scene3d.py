"""The viser 3D view: a loopback server, the scene's geometry, and a loop that never waits on it."""

from __future__ import annotations

import socket
import threading
import time
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest

from octscan.config import load_config
from octscan.processes import free_loopback_port
from octscan.scan.scenario import Scenario, build_scenario
from octscan.viz.scene3d import (
    Scene3D,
    SceneState,
    SceneUpdater,
    bscan_half_side_mm,
    thin_polyline,
    wxyz_of,
)
from octscan.viz.scene_updater import UNWATCHED_POLL_S
from octscan.world.oct_settings import BScanSettings
from octscan.world.tissue_board import BoardSpec, board_pose_c0

SETTINGS = BScanSettings(depth_samples=64, a_lines=128)
"""A small B-scan: these tests are about geometry and plumbing, not image quality."""


def free_port() -> int:
    return free_loopback_port()


def rotation_of(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(c) for c in wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def polar(value: int = 128) -> np.ndarray:
    return np.full((SETTINGS.depth_samples, SETTINGS.a_lines), value, np.uint8)


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return build_scenario(load_config(None))


@pytest.fixture
def scene(sc: Scenario) -> Iterator[Scene3D]:
    s = Scene3D(sc.model, sc.plane, port=free_port(), board=BoardSpec(), bscan_settings=SETTINGS)
    try:
        yield s
    finally:
        s.close()


# ---- the server ----------------------------------------------------------------------------------


def test_server_serves_its_page_on_the_given_loopback_port_and_frees_it(sc: Scenario) -> None:
    port = free_port()
    scene = Scene3D(sc.model, sc.plane, host="127.0.0.1", port=port)
    try:
        assert scene.url == f"http://127.0.0.1:{port}"
        with urllib.request.urlopen(scene.url + "/", timeout=5) as response:
            assert response.status == 200
            assert "text/html" in response.headers.get("Content-Type", "")
            assert b"<html" in response.read(4096).lower()
    finally:
        scene.close()
    scene.close()  # idempotent
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    # The port can be served again (the client's TIME_WAIT only blocks binds without reuse).
    again = Scene3D(sc.model, sc.plane, port=port)
    try:
        assert again.url.endswith(f":{port}")
    finally:
        again.close()


def test_a_port_in_use_is_refused_not_silently_moved(sc: Scenario) -> None:
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        port = blocker.getsockname()[1]
        with pytest.raises(OSError, match=f"port {port}"):
            Scene3D(sc.model, sc.plane, port=port)


def test_update_after_close_raises(sc: Scenario) -> None:
    scene = Scene3D(sc.model, sc.plane, port=0)
    scene.close()
    with pytest.raises(RuntimeError, match="closed"):
        scene.update(SceneState.from_q(sc.q_initial))


# ---- the scene's geometry ------------------------------------------------------------------------


def q_moved(sc: Scenario) -> np.ndarray:
    return sc.q_initial + np.array([0.4, -0.3, 5.0, 6.0, -4.0])


def test_camera_and_instrument_follow_the_model(sc: Scenario, scene: Scene3D) -> None:
    q = q_moved(sc)
    scene.update(SceneState.from_q(q))
    probe = sc.model.probe(q)
    t_c0_ck = np.array([q[3], q[4], 0.0])
    np.testing.assert_allclose(scene.camera.position, t_c0_ck)
    np.testing.assert_allclose(scene.camera.wxyz, [1.0, 0.0, 0.0, 0.0])  # R_c0_ck = I
    bending = np.asarray(scene.bending.points)
    probe_seg = np.asarray(scene.probe.points)
    # float32 on the wire: a few micrometres at 100 mm.
    np.testing.assert_allclose(probe_seg[-1, 1], probe.t_c0_oct, atol=1e-4)
    np.testing.assert_allclose(bending[0, 0], sc.model.t_ck_ch + t_c0_ck, atol=1e-4)
    np.testing.assert_allclose(bending[-1, 1], probe_seg[0, 0], atol=1e-6)  # one instrument
    tip = sc.model.point_ck(q[:3], sc.model.instrument.bending_length_mm)[0] + t_c0_ck
    np.testing.assert_allclose(probe_seg[0, 0], tip, atol=1e-4)
    # The probe is straight along n, its length the model's.
    along = probe_seg[-1, 1] - probe_seg[0, 0]
    np.testing.assert_allclose(np.linalg.norm(along), sc.model.instrument.probe_length_mm, 1e-5)
    np.testing.assert_allclose(along / np.linalg.norm(along), probe.n, atol=1e-5)
    # The bending section is an arc: its points are equidistant (constant curvature).
    arc = np.linalg.norm(bending[1:, 1] - bending[1:, 0], axis=1)
    np.testing.assert_allclose(arc, arc[0], rtol=1e-4)


def test_bscan_lies_in_the_imaging_plane_centred_on_the_lens(sc: Scenario, scene: Scene3D) -> None:
    q = q_moved(sc)
    assert not scene.bscan.visible  # nothing to show before the first B-scan
    scene.update(SceneState.from_q(q, bscan_polar=polar()))
    probe = sc.model.probe(q)
    assert scene.bscan.visible
    np.testing.assert_allclose(scene.bscan.position, probe.t_c0_oct)
    R = rotation_of(scene.bscan.wxyz)
    np.testing.assert_allclose(R[:, 2], probe.n, atol=1e-9)  # the quad's normal is n
    R_c0_oct = sc.model.frame_ck(q[:3], sc.model.instrument.lens_sigma_mm)
    np.testing.assert_allclose(R, R_c0_oct, atol=1e-9)  # image x, y = F_OCT's x, y
    np.testing.assert_allclose(scene.lens.position, probe.t_c0_oct)
    np.testing.assert_allclose(rotation_of(scene.lens.wxyz)[:, 2], probe.n, atol=1e-9)
    half = SETTINGS.sheath_inner_radius_mm + (SETTINGS.depth_samples - 1) * SETTINGS.depth_pixel_mm
    assert bscan_half_side_mm(SETTINGS) == pytest.approx(half)
    assert scene.bscan.render_width == pytest.approx(2 * half)
    assert scene.bscan.render_height == pytest.approx(2 * half)


def test_bscan_texture_is_the_probes_view_and_changes_with_each_new_scan(
    sc: Scenario, scene: Scene3D
) -> None:
    scene.update(SceneState.from_q(sc.q_initial, bscan_polar=polar(200)))
    first = scene.bscan.image
    assert first.shape == (scene.bscan_size_px, scene.bscan_size_px, 3)
    c = scene.bscan_size_px // 2
    assert first[c, c, 0] == 0  # inside the sheath: black
    assert first[0, 0, 0] == 0  # beyond the last row: black
    ring = int(0.7 * c)
    assert first[c, c + ring, 0] > 150  # the tissue's grey level
    scene.update(SceneState.from_q(sc.q_initial, bscan_polar=polar(200)))
    assert scene.bscan.image is not first  # a new scan object: a new texture
    same = scene.bscan.image
    scene.update(SceneState.from_q(q_moved(sc), bscan_polar=None))  # no scan: keep the last
    assert scene.bscan.image is same


def test_board_tissue_and_paths(sc: Scenario, scene: Scene3D) -> None:
    R_board, t_board = board_pose_c0(BoardSpec(), sc.plane)
    assert scene.board is not None
    np.testing.assert_allclose(rotation_of(scene.board.wxyz), R_board, atol=1e-9)
    w, h = BoardSpec().size_mm
    centre = t_board + R_board @ [w / 2, h / 2, 0]
    assert sc.plane.signed_height_mm(scene.board.position) == pytest.approx(0.05)
    np.testing.assert_allclose(
        scene.board.position - 0.05 * sc.plane.m, centre, atol=1e-9
    )  # the board's centre
    assert scene.board.render_width == pytest.approx(w + BoardSpec().square_mm, rel=0.01)
    verts = np.asarray(scene.tissue.vertices, dtype=float)
    np.testing.assert_allclose(verts @ sc.plane.m - sc.plane.m @ sc.plane.point_mm, 0, atol=1e-3)

    path = sc.path_axis_mm
    assert not scene.desired.visible and not scene.travelled.visible
    lens = []
    sizes = []
    for i in range(5):
        q = sc.q_initial + i * np.array([0.02, 0.01, 0.5, 0.3, 0.2])
        lens.append(sc.model.probe(q).t_c0_oct)
        scene.update(SceneState.from_q(q, path, np.array(lens), k=i))
        sizes.append(len(scene.travelled.points) if scene.travelled.visible else 0)
        np.testing.assert_allclose(scene.target.position, path[i])
    assert sizes == [0, 1, 2, 3, 4]  # the travelled path grows, one segment a step
    np.testing.assert_allclose(scene.travelled.points[-1, 1], lens[-1], atol=1e-4)
    assert scene.desired.visible and len(scene.desired.points) == len(path) - 1
    np.testing.assert_allclose(scene.desired.points[0, 0], path[0], atol=1e-4)
    scene.update(SceneState.from_q(sc.q_initial))
    assert not scene.desired.visible and not scene.target.visible
    assert not scene.travelled.visible


def test_long_travelled_paths_are_thinned_keeping_the_last_point() -> None:
    pts = np.cumsum(np.ones((10_001, 3)), axis=0)
    thin = thin_polyline(pts, 2000)
    assert len(thin) <= 2000
    np.testing.assert_array_equal(thin[0], pts[0])
    np.testing.assert_array_equal(thin[-1], pts[-1])


def test_wxyz_round_trips_a_rotation(sc: Scenario) -> None:
    R = sc.model.frame_ck(q_moved(sc)[:3], 43.5)
    np.testing.assert_allclose(rotation_of(wxyz_of(R)), R, atol=1e-12)


# ---- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"q_ins": np.zeros(2)}, "q_ins"),
        ({"q_ins": None}, "q_ins"),
        ({"q_ins": ["a", "b", "c"]}, "q_ins"),
        ({"camera_position_c0_mm": None}, "camera_position_c0_mm"),
        ({"q_ins": [0.0, np.nan, 1.0]}, "q_ins"),
        ({"camera_position_c0_mm": np.zeros((3, 1))}, "camera_position_c0_mm"),
        ({"camera_position_c0_mm": [0.0, np.inf, 0.0]}, "camera_position_c0_mm"),
        ({"desired_path_c0_mm": np.zeros((4, 2))}, "desired_path_c0_mm"),
        ({"desired_path_c0_mm": np.zeros((0, 3))}, "desired_path_c0_mm"),
        ({"travelled_c0_mm": np.full((3, 3), np.nan)}, "travelled_c0_mm"),
        ({"travelled_c0_mm": np.zeros(3)}, "travelled_c0_mm"),
        ({"bscan_polar": np.zeros((8, 8), np.float32)}, "bscan_polar"),
        ({"bscan_polar": np.zeros((8, 8, 3), np.uint8)}, "bscan_polar"),
        ({"k": 3}, "k"),
        ({"k": 10, "desired_path_c0_mm": np.zeros((10, 3))}, "k"),
        ({"k": 1.5, "desired_path_c0_mm": np.zeros((10, 3))}, "k"),
    ],
)
def test_bad_state_names_the_field(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"q_ins": np.zeros(3), "camera_position_c0_mm": np.zeros(3)}
    args.update(kwargs)
    with pytest.raises(ValueError, match=f"^{field}:"):
        SceneState(**args)  # type: ignore[arg-type]


def test_from_q_checks_q() -> None:
    with pytest.raises(ValueError, match="^q:"):
        SceneState.from_q(np.zeros(4))
    with pytest.raises(ValueError, match="^q:"):
        SceneState.from_q(np.array([0, 0, np.nan, 0, 0]))


def test_a_bscan_of_another_layout_is_refused(sc: Scenario, scene: Scene3D) -> None:
    wrong = np.zeros((SETTINGS.depth_samples + 1, SETTINGS.a_lines), np.uint8)
    with pytest.raises(ValueError, match="^bscan_polar:"):
        scene.update(SceneState.from_q(sc.q_initial, bscan_polar=wrong))


def test_bad_construction_arguments(sc: Scenario) -> None:
    with pytest.raises(ValueError, match="^port:"):
        Scene3D(sc.model, sc.plane, port=70_000)
    with pytest.raises(ValueError, match="^rate_hz:"):
        SceneUpdater(SlowScene(0.0), rate_hz=0.0)


# ---- the updater: newest state wins, the publisher never waits -----------------------------------


class SlowScene:
    """A fake scene whose update takes ``delay_s``; records what it was given."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.seen: list[SceneState] = []
        self.started = threading.Event()

    def update(self, state: SceneState) -> None:
        self.started.set()
        time.sleep(self.delay_s)
        self.seen.append(state)


def states(n: int) -> list[SceneState]:
    return [SceneState.from_q(np.array([0.0, 0.0, float(i), 0.0, 0.0])) for i in range(n)]


def test_updater_drops_older_states_and_applies_the_last() -> None:
    fake = SlowScene(0.01)
    batch = states(100)
    with SceneUpdater(fake, rate_hz=50.0) as updater:
        for s in batch:
            updater.publish(s)
        assert updater.wait_idle(timeout_s=5.0)
        assert fake.seen[-1] is batch[-1]
        assert len(fake.seen) < 10
        assert updater.applied == len(fake.seen)
        assert updater.published == 100
        assert updater.dropped == 100 - len(fake.seen)
        assert updater.last_applied is batch[-1]


def test_publish_never_waits_on_a_slow_update() -> None:
    fake = SlowScene(0.3)
    batch = states(200)
    with SceneUpdater(fake, rate_hz=100.0) as updater:
        updater.publish(batch[0])
        assert fake.started.wait(2.0)  # an update is now in progress
        durations = []
        for s in batch[1:]:
            t0 = time.perf_counter()
            updater.publish(s)
            durations.append(time.perf_counter() - t0)
        assert max(durations) < 1e-3, f"publish took up to {max(durations) * 1e3:.3f} ms"
        assert np.median(durations) < 1e-4
        assert updater.wait_idle(timeout_s=5.0)
        assert fake.seen == [batch[0], batch[-1]]


def test_updater_respects_its_rate() -> None:
    fake = SlowScene(0.0)
    rate_hz = 20.0
    with SceneUpdater(fake, rate_hz=rate_hz) as updater:
        t_end = time.monotonic() + 0.5
        i = 0
        while time.monotonic() < t_end:
            updater.publish(states(1)[0])
            i += 1
            time.sleep(0.001)
        updater.wait_idle()
    # 0.5 s at 20 Hz: about 10 updates, one more for the first without waiting.
    assert 5 <= len(fake.seen) <= 0.5 * rate_hz + 2


def test_a_failing_update_is_counted_and_the_updater_goes_on() -> None:
    class Failing:
        calls = 0

        def update(self, state: SceneState) -> None:
            self.calls += 1
            if self.calls == 1:
                raise ValueError("bscan_polar: bad")

    fake = Failing()
    with SceneUpdater(fake, rate_hz=100.0) as updater:
        updater.publish(states(1)[0])
        assert updater.wait_idle()
        updater.publish(states(1)[0])
        assert updater.wait_idle()
        assert updater.errors == 1 and fake.calls == 2
        assert isinstance(updater.last_error, ValueError)


def test_updater_drives_a_real_scene(sc: Scenario, scene: Scene3D, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    q = q_moved(sc)
    assert scene.viewers() == 0  # no browser here: one is made up, as if it watched
    monkeypatch.setattr(scene, "viewers", lambda: 1)
    with SceneUpdater(scene, rate_hz=30.0) as updater:
        updater.publish(SceneState.from_q(sc.q_initial))
        updater.publish(SceneState.from_q(q, bscan_polar=polar()))
        assert updater.wait_idle()
    assert updater.errors == 0
    np.testing.assert_allclose(scene.lens.position, sc.model.probe(q).t_c0_oct)
    updater.publish(SceneState.from_q(sc.q_initial))  # after close: dropped, no error
    assert updater.dropped >= 1


def test_a_dropped_states_bscan_reaches_the_scene_with_a_newer_state() -> None:
    fake = SlowScene(0.2)
    scan = polar()
    with SceneUpdater(fake, rate_hz=100.0) as updater:
        updater.publish(states(1)[0])
        assert fake.started.wait(2.0)
        with_scan = SceneState.from_q(np.zeros(5), bscan_polar=scan)
        newest = SceneState.from_q(np.ones(5))  # no B-scan: "keep the last"
        updater.publish(with_scan)
        updater.publish(newest)
        assert updater.wait_idle(timeout_s=5.0)
    applied = fake.seen[-1]
    assert applied.bscan_polar is scan
    np.testing.assert_array_equal(applied.q_ins, newest.q_ins)
    assert updater.dropped == 1


class Watched(SlowScene):
    """A fake scene with ``viewers()``: how many watch it is set by the test."""

    def __init__(self) -> None:
        super().__init__(0.0)
        self.n_viewers = 0

    def viewers(self) -> int:
        return self.n_viewers


def test_nothing_is_applied_while_nobody_watches_and_the_newest_once_someone_does() -> None:
    fake = Watched()
    scan = polar()
    with SceneUpdater(fake, rate_hz=100.0) as updater:
        updater.publish(SceneState.from_q(np.zeros(5), bscan_polar=scan))
        assert updater.wait_idle()
        newest = SceneState.from_q(np.ones(5))  # no B-scan: "keep the last"
        updater.publish(newest)
        assert updater.wait_idle()
        time.sleep(3 * UNWATCHED_POLL_S)  # the updater looks for a viewer meanwhile
        assert fake.seen == [] and updater.applied == 0
        assert updater.unwatched == 2
        fake.n_viewers = 1  # a browser opens the 3D view
        deadline = time.monotonic() + 5.0
        while not fake.seen:
            assert time.monotonic() < deadline, "a viewer came, the held state was not applied"
            time.sleep(0.01)
        assert updater.wait_idle()
    assert len(fake.seen) == 1
    np.testing.assert_array_equal(fake.seen[0].q_ins, newest.q_ins)
    assert fake.seen[0].bscan_polar is scan  # with the newest B-scan, published before it
    assert updater.applied == 1


def test_a_watched_scene_is_updated_as_before() -> None:
    fake = Watched()
    fake.n_viewers = 2
    batch = states(3)
    with SceneUpdater(fake, rate_hz=100.0) as updater:
        for s in batch:
            updater.publish(s)
            assert updater.wait_idle()
    assert fake.seen == batch and updater.unwatched == 0
