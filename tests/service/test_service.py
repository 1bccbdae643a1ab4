"""The service on the twin: a scan scripted through the API, its files, its streams, bad input.

One real-time ``bridge-sim`` process, one ``octscan controller`` process and the web runtime in
this process for the module, on loopback ports: the layout ``octscan demo`` runs.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from octscan.bridge import cdr
from octscan.bridge import messages as msg
from octscan.controller.recording import read_recording, recording_summary
from octscan.controller.runtime import ControllerRuntime
from octscan.scan.scenario import build_scenario
from octscan.service.app import unpack
from twin_service import wait_until

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory, twin_service, scan_end) -> Any:
    """The twin, a controller process of its own, the web runtime here.

    Its path checks get 30 s, not 1.5: the checks here are about what the model reaches, and a
    slow run's 1.5 s ran out before the first point (every point "not checked"; the budget is
    tests/service/test_workers.py's and test_path_check.py's); 10 s once gave 0 % reachable
    beside a busy loop."""
    scans = tmp_path_factory.mktemp("scans")
    with twin_service(scans, "service.path_check_budget_s=30", split=True) as (client, web, config):
        yield {"client": client, "runtime": web, "config": config, "wait": scan_end}


@pytest.fixture(scope="module")
def finished_scan(service: dict[str, Any]) -> dict[str, Any]:
    client = service["client"]
    r = client.post("/api/path", json={"image_points": POLYLINE})
    assert r.status_code == 200, r.text
    start = client.post("/api/scan/start")
    assert start.status_code == 200, start.text
    scan_id = start.json()["id"]
    final = service["wait"](client, scan_id)
    return {"id": scan_id, "final": final}


def test_the_service_sees_the_bridge_and_publishes_its_state(service):
    status = service["client"].get("/api/status").json()
    assert status["bridge"]["alive"] and status["bridge"]["time_mode"] == "realtime"
    assert status["perception_mode"] == "model"
    assert len(status["telemetry"]["q"]) == 5


def test_a_scan_scripted_through_the_api_finishes_with_metrics_like_sim_runs(
    finished_scan, service
):
    client = service["client"]
    assert finished_scan["final"]["state"] == "done", finished_scan["final"]
    m = client.get(f"/api/scans/{finished_scan['id']}/metrics").json()
    # The same keys as `octscan sim run`; on the real-time twin the errors are those of a
    # real-time scan: `sim run` on this path gives 133 steps (179 before the contact hysteresis
    # of issue 16, which spends fewer steps re-approaching a lost contact); with the earlier
    # controller `sim run --set sim.transport=bridge` gave 179 steps, image
    # error 0.95 px mean, 8.8 px max, coverage 1.0 (docs/service.md); in real time, quiet,
    # 1.1-2.9 px and 0.99-1.0; in a full test run beside a busy loop on two cores up to 4.9 px
    # and down to 0.78. How well it tracks under load is bench/bench_console_load.py's figure:
    # these bounds are loose, and still fail a scan that does not track (the console-open
    # scans before the controller had its own process: 18-29 px, coverage 0-0.42).
    for key in ("steps", "image_err_px_mean", "image_err_px_max", "contact_ratio", "path_coverage"):
        assert key in m
    assert m["done"] and m["path_coverage"] >= 0.6, m
    assert 120 <= m["steps"] <= 400, m
    assert m["image_err_px_mean"] < 8.0, m


def test_the_scan_leaves_a_report_and_a_recording_that_replays(finished_scan, service):
    client, runtime = service["client"], service["runtime"]
    scan_id = finished_scan["id"]
    report = client.get(f"/api/scans/{scan_id}/report")
    assert report.status_code == 200, report.text
    directory = runtime.scan(scan_id).directory
    assert (directory / "report" / "report.html").is_file()
    # Its along-path image drawn from the B-scans the tracking steps used, which the report's
    # worker reads back from the recording: one per tracking step, none missing.
    along = json.loads((directory / "report" / "report.json").read_text())["along_path"]
    timeline = (directory / "timeline.csv").read_text().splitlines()
    mode = timeline[0].split(",").index("mode")
    tracking = sum(row.split(",")[mode] == "tracking" for row in timeline[1:])
    assert along is not None and tracking > 0
    assert tracking - 2 <= along["bscans"] <= tracking, (along["bscans"], tracking)
    recording = directory / "scan.mcap"
    summary = recording_summary(recording)
    topics = {t for t in summary["topics"]}
    for topic in ("/camera/frame", "/oct/bscan", "/state/joints", "/cmd/joints", "/telemetry",
                  "/path"):  # fmt: skip
        assert topic in topics, topics
    first_frame = next(m for m in read_recording(recording) if m.topic == "/camera/frame")
    frame = cdr.decode(msg.EndoscopeFrame, first_frame.data)
    image = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)
    telemetry = [m.json() for m in read_recording(recording) if m.topic == "/telemetry"]
    assert len(telemetry) == client.get(f"/api/scans/{scan_id}/metrics").json()["steps"]
    download = client.get(f"/api/scans/{scan_id}/recording")
    assert download.status_code == 200 and download.content[:8] == recording.read_bytes()[:8]


def test_bad_requests_answer_4xx_with_a_message(service):
    client = service["client"]
    cases = [
        ("get", "/api/scans/nope", None, 404, "nope"),
        ("post", "/api/path", {"image_points": [[1, 2, 3]]}, 422, "image_points"),
        ("post", "/api/path", {"image_points": [[900, 100]]}, 422, "outside"),
        ("post", "/api/path", {"image_points": []}, 422, "empty"),
        ("post", "/api/path", {}, 422, "either"),
        ("post", "/api/path", {"image_points": [[1, 2]], "speed": 3}, 422, "speed"),
        ("post", "/api/path", {"preset": "spiral"}, 422, "spiral"),
        ("post", "/api/path", {"image_points": [[100, 100]], "visibility_rect_px": [5, 5, 1, 1]},
         422, "visibility_rect_px"),
        ("post", "/api/scan/pause", None, 409, "no scan"),
    ]  # fmt: skip
    for method, url, body, code, word in cases:
        r = (
            getattr(client, method)(url, json=body)
            if body is not None
            else getattr(client, method)(url)
        )
        assert r.status_code == code, (url, body, r.text)
        assert word in r.text, (url, r.text)
    r = client.post("/api/path", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_bad_requests_do_not_change_a_running_scan_and_it_can_be_aborted(service):
    client = service["client"]
    assert client.post("/api/path", json={"preset": "circle"}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    time.sleep(1.0)
    before = client.get(f"/api/scans/{scan_id}").json()
    assert before["state"] in ("positioning", "tracking")
    for r in (
        client.post("/api/scan/start"),
        client.post("/api/path", json={"image_points": POLYLINE}),
        client.post("/api/scan/resume"),
        client.post("/api/path", json={"image_points": [[-5, 0]]}),
    ):
        assert 400 <= r.status_code < 500, r.text
    time.sleep(0.5)
    during = client.get(f"/api/scans/{scan_id}").json()
    assert during["state"] in ("positioning", "tracking") and during["steps"] > before["steps"]
    assert client.post("/api/scan/pause").status_code == 200
    time.sleep(0.5)
    paused = client.get(f"/api/scans/{scan_id}").json()
    assert paused["state"] == "paused"
    time.sleep(0.3)
    assert client.get(f"/api/scans/{scan_id}").json()["steps"] == paused["steps"]
    assert client.post("/api/scan/resume").status_code == 200
    time.sleep(0.5)
    assert client.get(f"/api/scans/{scan_id}").json()["steps"] > paused["steps"]
    assert client.post("/api/scan/abort").status_code == 200
    final = service["wait"](client, scan_id)
    assert final["state"] == "aborted"
    assert (service["runtime"].scan(scan_id).directory / "scan.mcap").is_file()


def test_the_streams_send_frames_bscans_and_telemetry(service):
    client = service["client"]
    with client.websocket_connect("/ws/telemetry") as ws:
        t = json.loads(ws.receive_text())
        assert "mode" in t and "loop_hz" in t
    with client.websocket_connect("/ws/frames") as ws:
        header, jpeg = unpack(ws.receive_bytes())
        assert header["width_px"] == 640 and "overlay" in header and header["stamp_ns"] > 0
        assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (480, 640, 3)
    with client.websocket_connect("/ws/bscans") as ws:
        header, jpeg = unpack(ws.receive_bytes())
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (header["depth_samples"], header["a_lines"])


def test_an_image_stream_sends_at_most_max_hz_the_newest_each_time(service):
    client = service["client"]
    # The B-scans come at 50 Hz: at max_hz=5, five a second, each newer than the last.
    with client.websocket_connect("/ws/bscans?max_hz=5") as ws:
        t0, seqs = time.monotonic(), []
        for _ in range(4):
            seqs.append(unpack(ws.receive_bytes())[0]["seq"])
        elapsed_s = time.monotonic() - t0
    assert elapsed_s >= 3 * 0.2 * 0.9, (elapsed_s, seqs)  # at least 3 intervals of 0.2 s
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), seqs
    assert seqs[-1] - seqs[0] >= 6, seqs  # the newest each time, not the next in line
    for bad, says in (("fast", "must be a number"), ("0", "must be > 0"), ("nan", "must be > 0")):
        with client.websocket_connect(f"/ws/frames?max_hz={bad}") as ws:
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_bytes()
        assert closed.value.code == 1008 and says in closed.value.reason, closed.value.reason


def test_a_client_that_falls_behind_gets_the_newest_message_not_a_queue(service):
    """``?window=N``: at most N messages unacknowledged; any text message acknowledges one."""
    client = service["client"]
    bscans = service["runtime"].client.bscans

    def newest_reaches(seq: int, timeout_s: float = 20.0) -> None:
        """Wait (on the condition, not a clock) until the bridge has published B-scan ``seq``."""
        deadline = time.monotonic() + timeout_s
        while bscans.latest().header.seq < seq:
            assert time.monotonic() < deadline, ("no B-scan", seq)
            time.sleep(0.02)

    # Without flow control a slow reader gets the next in line (the stream queues for it): while
    # it reads nothing, 20 newer B-scans come; what it then reads is not the newest. (The sender
    # takes the newest each time, so a web process briefly behind skips a few: +3 was seen.)
    with client.websocket_connect("/ws/bscans") as ws:
        first = unpack(ws.receive_bytes())[0]["seq"]
        newest_reaches(first + 20)
        queued = unpack(ws.receive_bytes())[0]["seq"]
    assert queued - first < 10, (first, queued)
    # With ?window=2 the service sends two, then waits for an acknowledgement; the next after it
    # is the newest, not the one after the second.
    with client.websocket_connect("/ws/bscans?window=2") as ws:
        first = unpack(ws.receive_bytes())[0]["seq"]
        second = unpack(ws.receive_bytes())[0]["seq"]  # the window's second
        newest_reaches(second + 25)
        ws.send_text("1")
        third = unpack(ws.receive_bytes())[0]["seq"]
    assert second > first and third - second >= 20, (first, second, third)
    with client.websocket_connect("/ws/telemetry?window=1") as ws:
        ws.receive_text()
        ws.send_text("1")
        assert json.loads(ws.receive_text())  # the next, once acknowledged
    for bad, says in (("0", "must be >= 1"), ("x", "must be an integer"), ("65", "<= 64")):
        for path in ("/ws/frames", "/ws/telemetry"):
            with client.websocket_connect(f"{path}?window={bad}") as ws:
                with pytest.raises(WebSocketDisconnect) as closed:
                    ws.receive_bytes() if path == "/ws/frames" else ws.receive_text()
            assert closed.value.code == 1008 and says in closed.value.reason, closed.value.reason


def test_scans_of_an_earlier_run_are_listed_from_their_files(service, finished_scan):
    config = service["config"]
    # Only the loading part of a controller runtime: no second bridge client.
    again = ControllerRuntime.__new__(ControllerRuntime)
    again.base, again._scans = build_scenario(config), {}
    again.recordings_dir = Path(config.service.recordings_dir)
    again._load_finished_scans()
    assert finished_scan["id"] in again._scans
    assert again._scans[finished_scan["id"]].metrics["steps"] > 0


def test_the_path_check_shades_what_the_model_cannot_reach(service):
    client = service["client"]
    # The dry run starts where the robot is now. The earlier tests leave it wherever their scans
    # ended (an aborted circle, a polyline that under load may end at a limit), so it goes home
    # first: the claim here is what the model reaches from q_initial.
    assert client.post("/api/home").status_code == 200
    home = wait_until(lambda: (h := client.get("/api/home").json())["state"]
                      in ("done", "stopped") and h, 30.0)  # fmt: skip
    assert home["state"] == "done", home
    reachable = client.post("/api/path/check", json={"image_points": POLYLINE})
    assert reachable.status_code == 200, reachable.text
    body = reachable.json()
    assert body["reachable_fraction"] > 0.5, body["stretches"]
    assert len(body["per_point"]) == sum(s["last"] - s["first"] + 1 for s in body["stretches"])
    assert all(s["reason"] for s in body["stretches"] if not s["reachable"])
    assert body["wall_time_s"] < body["real_time_s"]
    rectangle = [[180, 200], [460, 200], [460, 320], [180, 320]]
    check = client.post("/api/path/check", json={"image_points": rectangle}).json()
    blocked = [s for s in check["stretches"] if not s["reachable"]]
    assert blocked and "joint limit" in blocked[0]["reason"]
    assert client.post("/api/path/check", json={"image_points": [[999, 1]]}).status_code == 422


def test_controller_options_come_with_the_path(service):
    client = service["client"]
    for options, word in (({"contact_mm": 0.5}, "contact_mm"),
                          ({"weights": {"nope": 1.0}}, "nope"),
                          ({"speed": 2}, "speed")):  # fmt: skip
        r = client.post("/api/path", json={"image_points": POLYLINE, "options": options})
        assert r.status_code == 422 and word in r.text, r.text
    options = {"max_steps": 25, "weights": {"image": 0.5}}
    r = client.post("/api/path", json={"image_points": POLYLINE, "options": options})
    assert r.status_code == 200, r.text
    scan_id = client.post("/api/scan/start").json()["id"]
    final = service["wait"](client, scan_id)
    assert final["steps"] == 25 and final["state"] == "stalled"
    assert final["reason"].startswith("step budget (control.max_steps = 25) spent")
    # The scan ran with them: its recorded configuration says so.
    recording = service["runtime"].scan(scan_id).directory / "scan.mcap"
    path = next(m.json() for m in read_recording(recording) if m.topic == "/path")
    assert path["config"]["control"]["weights"]["image"] == 0.5
    assert path["config"]["control"]["max_steps"] == 25


def test_the_controller_refuses_requests_not_signed_with_its_key(service):
    import os

    from octscan.controller.scans import RequestRefused
    from octscan.service.controller_link import RemoteController

    web = service["runtime"]
    rogue = RemoteController(web.link.session, service["config"].bridge.robot_id, os.urandom(32))
    try:
        for op in ("start", "estop_reset", "ack", "lease"):
            with pytest.raises(RequestRefused) as refused:
                rogue.call(op, {"holder": "rogue"} if op == "lease" else {})
            assert refused.value.status_code == 403 and "bad signature" in str(refused.value)
    finally:
        rogue.close()
    assert web.link.call("state")["bridge"]["alive"]  # the web process's own key still works
