"""What the console reads from the service: the E-stop, stream health, events, the live
along-path image, the plain-words reason the probe is still, the path check in pixels, and the
console itself at ``/``.

One real-time twin and one runtime for the module, on loopback.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from octscan.bridge.messages import BridgeStatus
from octscan.service.app import create_app
from twin_service import local_client

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


def test_status_tells_the_console_the_frame_size_rates_and_default_rectangle(service, until):
    status = service["client"].get("/api/status").json()
    config = service["config"]
    assert status["frame_size_px"] == [config.camera.width_px, config.camera.height_px]
    assert status["camera_rate_hz"] == config.twin.camera_rate_hz
    assert status["oct_rate_hz"] == config.twin.oct_rate_hz
    assert status["default_visibility_rect_px"] == list(config.control.visibility_rect_px)
    assert status["estop_engaged"] is False
    idle = until(lambda: (t := service["client"].get("/api/status").json()["telemetry"])
                 and t["why_still"] == "no scan running" and t)  # fmt: skip
    assert idle["mode"] == "idle" and idle["scan_state"] is None


def test_stream_health_lists_every_bridge_stream_with_rate_and_age(service, until):
    client, config = service["client"], service["config"]

    def rate(key: str) -> float:
        return float(client.get("/api/streams").json().get(key, {}).get("rate_hz", 0.0))

    until(lambda: rate("oct/bscan") > 0.7 * config.twin.oct_rate_hz
          and rate("camera/frame") > 0.6 * config.twin.camera_rate_hz)  # fmt: skip
    s = client.get("/api/streams").json()
    # Keyed by the protocol's key suffixes (shared/PROTOCOL.md).
    assert {"camera/frame", "oct/bscan", "state/joints", "status", "heartbeat/bridge"} <= set(s)
    assert s["oct/bscan"]["rate_hz"] == pytest.approx(config.twin.oct_rate_hz, rel=0.3)
    assert s["camera/frame"]["rate_hz"] == pytest.approx(config.twin.camera_rate_hz, rel=0.4)
    assert 0 <= s["camera/frame"]["age_s"] < 0.5 and s["camera/frame"]["received"] > 0


def test_events_are_numbered_and_read_since_a_number(service):
    client, runtime = service["client"], service["runtime"]
    runtime.event("test", "first")
    runtime.event("test", "second")
    events = client.get("/api/events").json()
    numbers = [e["n"] for e in events]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
    last_two = client.get(f"/api/events?since={numbers[-3]}").json()
    assert [e["text"] for e in last_two] == ["first", "second"]
    assert client.get("/api/events?since=-1").status_code == 422


def test_the_path_check_gives_the_desired_points_in_the_image(service):
    client = service["client"]
    r = client.post("/api/path/check", json={"image_points": POLYLINE})
    assert r.status_code == 200, r.text
    check = r.json()
    points = np.array(check["points_px"])
    assert points.shape[1] == 2 and len(points) == check["stretches"][-1]["last"] + 1
    # The resampled path starts and ends where it was drawn.
    assert np.linalg.norm(points[0] - POLYLINE[0]) < 3
    assert np.linalg.norm(points[-1] - POLYLINE[-1]) < 3


def test_a_scan_grows_its_along_path_image_and_says_why_the_probe_is_still(service, until):
    client = service["client"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    # Before tracking: no image yet (204, not an error the browser logs).
    first = client.get(f"/api/scans/{scan_id}/along_path.png")
    assert first.status_code in (200, 204)
    telemetry = until(lambda: (t := client.get("/api/status").json()["telemetry"])
                      and t.get("mode") == "tracking" and t)  # fmt: skip
    assert telemetry["thresholds"] == {
        "orientation": service["config"].control.orientation_threshold,
        "image_px": service["config"].control.image_threshold_px,
    }
    assert "why_still" in telemetry
    widths: list[int] = []

    def grown() -> bool:
        r = client.get(f"/api/scans/{scan_id}/along_path.png")
        if r.status_code == 200:
            image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_GRAYSCALE)
            widths.append(image.shape[1])
        return len(widths) >= 2 and widths[-1] > widths[0]

    until(grown, 30.0)  # it grows as the scan goes (paused at once: the scan must still run)
    assert client.post("/api/scan/pause").status_code == 200, client.get("/api/status").json()
    paused = until(lambda: (t := client.get("/api/status").json()["telemetry"])
                   and t.get("mode") == "paused" and t)  # fmt: skip
    assert paused["why_still"] == "paused by the operator"
    client.post("/api/scan/abort")
    service["wait"](client, scan_id)


def test_estop_latches_the_bridge_faults_the_scan_and_refuses_a_start_until_reset(service, until):
    client, runtime = service["client"], service["runtime"]
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    until(lambda: client.get(f"/api/scans/{scan_id}").json()["state"] in ("positioning",
                                                                          "tracking"))  # fmt: skip
    r = client.post("/api/estop", json={"reason": "test"})
    # The bridge has it from the web process, and the controller heard it too; its answer names
    # the scan it ended: final, or still ending past the controller's wait (ESTOP_WAIT_S; the
    # loop mid-step on a busy host). The bridge's own E-stop may have ended the scan before
    # the request came: the answer still names it (ESTOP_RECENT_S).
    said = r.json()
    assert r.status_code == 200 and said["estop_engaged"] is True and said["controller"] is True
    assert said["scan"] is not None and said["scan"]["id"] == scan_id, said
    assert said["scan"]["state"] in ("fault", "positioning", "tracking"), said
    # Final at once (its files come after it, the report from a low-priority worker: later
    # on a busy machine).
    final = service["wait"](client, scan_id, 5.0, files=False)
    assert final["state"] == "fault" and "E-stop" in final["reason"]
    service["wait"](client, scan_id)
    until(lambda: (s := runtime.client.status.latest()) and s.state == BridgeStatus.STATE_ESTOP)
    start = client.post("/api/scan/start")
    assert start.status_code == 409 and "E-stop" in start.json()["detail"]
    idle = until(lambda: (t := client.get("/api/status").json()["telemetry"])
                 and t.get("mode") == "idle" and t)  # fmt: skip
    assert idle["estop_engaged"] and "E-stop" in idle["why_still"]
    assert client.post("/api/estop", json={"reason": "x" * 500}).status_code == 422
    assert client.post("/api/estop", json={"bogus": 1}).status_code == 422
    r = client.post("/api/estop/reset")
    assert r.status_code == 200
    until(lambda: (s := runtime.client.status.latest()) and s.state != BridgeStatus.STATE_ESTOP)
    assert client.get("/api/status").json()["estop_engaged"] is False
    scan_id = client.post("/api/scan/start").json()["id"]
    client.post("/api/scan/abort")
    service["wait"](client, scan_id)


def test_the_console_is_served_at_the_root_or_says_how_to_build_it(service, tmp_path: Path):
    runtime = service["client"].web
    built = tmp_path / "dist"
    built.mkdir()
    (built / "index.html").write_text("<!doctype html><title>octscan console</title>")
    cfg = runtime.config
    runtime.config = cfg.model_copy(
        update={"service": cfg.service.model_copy(update={"console_dir": str(built)})}
    )
    try:
        client = service["client"]
        served = local_client(create_app(runtime, tokens=client.tokens), headers=client.headers)
        r = served.get("/")
        assert r.status_code == 200 and "octscan console" in r.text
        assert served.get("/api/status").status_code == 200  # the API still answers
        # The page itself needs no token (it asks for one); the API does.
        assert local_client(create_app(runtime, tokens=client.tokens)).get("/").status_code == 200
        assert (
            local_client(create_app(runtime, tokens=client.tokens)).get("/api/status").status_code
            == 401
        )
        runtime.config = cfg.model_copy(
            update={"service": cfg.service.model_copy(update={"console_dir": str(tmp_path / "no")})}
        )
        r = local_client(create_app(runtime, tokens=client.tokens)).get("/")
        assert r.status_code == 503 and "scripts/demo.sh" in r.text
    finally:
        runtime.config = cfg
