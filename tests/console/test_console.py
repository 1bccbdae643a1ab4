"""The operator console in Debian's chromium, driving a scan on the digital twin.

The surgeon's claims: a path drawn with the mouse (points, freehand, edit, undo, clear) is
checked before the scan, and the scan started from the console goes through positioning to
tracking and contact; pause, resume, abort and the E-stop act on the robot. The page works at
1280x800 and 1920x1080 without a console error (every test's page asserts it).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

import pytest
from console_scans import settle

if TYPE_CHECKING:
    from tests.console.conftest import ConsolePage, Demo

SIZES = ((1280, 800), (1920, 1080))
"""The issue's two sizes (conftest.VIEWPORTS'), each checked on the same page."""
PAGE_WAIT_MS = 30000
"""How long a test waits for the page to show what it must show. A bound on a condition, not
a latency (those are bench/'s): with the host taking a fifth to a third of the CPU as steal,
the engineer tab took over 5 s to draw and the 3D view's canvas over 20 s (software WebGL)."""


@pytest.fixture(autouse=True)
def idle_between_tests(demo: Demo) -> Any:
    """Each test starts with no scan running and the E-stop released."""
    yield
    settle(demo)


def test_a_path_drawn_with_the_mouse_is_scanned_positioning_then_tracking_in_contact(
    console: ConsolePage,
) -> None:
    console.open()
    console.draw_polyline()
    drawn = console.drawn()
    for (u, v), (du, dv) in zip(drawn, console.polyline, strict=True):
        assert abs(u - du) < 1.5 and abs(v - dv) < 1.5  # the canvas maps clicks to frame pixels
    assert console.wait_check() == "ok"
    console.screenshot("drawn-and-checked")
    page = console.page
    assert page.locator("#btn-start").is_enabled()
    # Every contact state and mode the badges show from here on, recorded by the page itself
    # (a poll every 40 ms missed the short positioning on a slow run: ['idle', 'tracking']).
    page.evaluate("""() => {
      const badge = document.querySelector('#contact');
      const mode = document.querySelector('#mode');
      const pause = document.querySelector('#btn-pause');
      window.contactSeen = [];
      window.modesSeen = [];
      window.pausedAt = null;

      // Pause as soon as the page shows tracking, by the button's own handler, from the page
      // itself: a slow page (a fresh clone's CI run, a busy machine) let Playwright's next
      // look come after the scan's ~8 s of tracking, the button disabled by then.
      // Tracking in contact (Algorithm 1, line 14): both badges, which a slow page may get
      // from different messages.
      const tryPause = () => {
        if (mode.dataset.mode === 'tracking' && badge.dataset.contact === '3'
            && window.pausedAt === null && !pause.disabled) {
          window.pausedAt = window.contactSeen.length;
          pause.click();
        }
      };
      new MutationObserver(() => { window.contactSeen.push(badge.dataset.contact); tryPause(); })
        .observe(badge, {attributes: true, attributeFilter: ['data-contact']});
      new MutationObserver(() => { window.modesSeen.push(mode.dataset.mode); tryPause(); })
        .observe(mode, {attributes: true, attributeFilter: ['data-mode']});
      new MutationObserver(tryPause)
        .observe(pause, {attributes: true, attributeFilter: ['disabled']});
    }""")
    page.click("#btn-start")
    console.wait_mode("paused", "done", timeout_s=45)
    # The modes shown, each once in the order they came (the page sets the badge per message).
    every = page.evaluate("() => window.modesSeen")
    shown = [m for i, m in enumerate(every) if i == 0 or m != every[i - 1]]
    assert "positioning" in shown, shown
    assert "tracking" in shown, shown
    assert page.evaluate("() => window.pausedAt") is not None, shown
    console.wait_mode("paused", timeout_s=20)
    scan = console.demo.api("api/status")["scan"]
    events = [e["text"] for e in console.demo.api("api/events?since=0")][-8:]
    assert scan["state"] == "paused", (scan, events)
    # Tracking means the last step held its thresholds, contact among them (Algorithm 1, line
    # 14): the badge said so before the pause.
    contact_seen = page.evaluate("() => window.contactSeen")
    assert "3" in contact_seen, contact_seen
    console.screenshot("tracking-in-contact")
    # The scan follows the service: the covered part grows, the plots get samples.
    stats = console.stats()
    assert stats["telemetry"] > 10
    covered = page.evaluate(
        "() => (window.octscan.view.overlay?.covered ?? []).filter(Boolean).length"
    )
    assert covered >= 1
    assert page.locator("#why").get_attribute("data-still") == "paused by the operator"
    k_paused = console.demo.api("api/status")["scan"]["k"]
    page.wait_for_timeout(500)
    assert console.demo.api("api/status")["scan"]["k"] == k_paused  # the probe holds
    page.click("#btn-resume")
    console.wait_mode("tracking", "positioning", "done", timeout_s=10)
    abort = page.locator("#btn-abort")
    if abort.is_enabled():  # (a scan that ends meanwhile disables it: the event then does nothing)
        abort.dispatch_event("click")
    final = console.wait_mode("aborted", "done", timeout_s=20)[-1]
    assert final in ("aborted", "done")
    if final == "done":
        # The scan ended between the page's look at Abort and the service getting it: the
        # service answers 409 (no scan running), which the browser logs. Seen beside a busy loop.
        console.expected.append("status of 409 (Conflict)")
    scan = console.demo.api("api/scans")[-1]
    assert scan["state"] == final


def test_freehand_edit_undo_and_clear(console: ConsolePage) -> None:
    console.open()
    page = console.page
    page.click("#tool-freehand")
    x0, y0 = console.frame_to_page(180, 300)
    page.mouse.move(x0, y0)
    page.mouse.down()
    # 16 pointer moves (each one waits for a busy page: 0.3 s on two cores with the demo).
    for i in range(1, 17):
        x, y = console.frame_to_page(180 + 15 * i, 300 - 60 * (i / 16) ** 2)
        page.mouse.move(x, y)
    page.mouse.up()
    stroke = console.drawn()
    assert 3 <= len(stroke) < 17  # simplified, still a curve
    assert stroke[0][0] == pytest.approx(180, abs=1.5)
    assert stroke[-1][0] == pytest.approx(420, abs=2)
    # Edit: drag the last point, then undo the drag.
    page.click("#tool-edit")
    last = stroke[-1]
    x, y = console.frame_to_page(*last)
    page.mouse.move(x, y)
    page.mouse.down()
    x2, y2 = console.frame_to_page(last[0], last[1] + 40)
    page.mouse.move(x2, y2, steps=5)
    page.mouse.up()
    assert console.drawn()[-1][1] == pytest.approx(last[1] + 40, abs=2)
    page.click("#btn-undo")
    assert console.drawn() == stroke
    # Right-click deletes a point; Ctrl+Z brings it back.
    page.click("#tool-points")
    console.click_frame(*stroke[1], button="right")
    assert len(console.drawn()) == len(stroke) - 1
    page.keyboard.press("Control+z")
    assert console.drawn() == stroke
    page.click("#btn-clear")
    assert console.drawn() == []
    assert not page.locator("#btn-start").is_enabled()
    page.click("#btn-undo")
    assert console.drawn() == stroke


def test_visibility_rectangle_is_drawn_and_sent_with_the_path(console: ConsolePage) -> None:
    console.open()
    page = console.page
    page.click("#tool-rect")
    x0, y0 = console.frame_to_page(100, 120)
    x1, y1 = console.frame_to_page(560, 420)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=8)
    page.mouse.up()
    rect = page.evaluate("() => window.octscan.editor.rect")
    assert rect == pytest.approx([100, 120, 560, 420], abs=1.5)

    # The path check (and Start's POST /api/path) carries the drawn rectangle.
    # The check of the whole polyline (a busy machine's clicks may come further apart than
    # the check's debounce: a check of the first two points may go out before).
    def whole(r: Any) -> bool:
        return r.url.endswith("/api/path/check") and len(r.post_data_json["image_points"]) == 3

    with page.expect_request(whole) as request:
        console.draw_polyline()
    body = request.value.post_data_json
    assert body["visibility_rect_px"] == pytest.approx(rect, abs=1e-9)
    sent = [c for point in body["image_points"] for c in point]
    assert sent == pytest.approx([c for point in console.polyline for c in point], abs=1.5)
    console.wait_check()


def test_unreachable_stretches_are_shaded_with_their_reason(console: ConsolePage) -> None:
    console.open()
    page = console.page
    page.click("#tool-points")
    # Far to the left and down: beyond the endoscope's reach (its tendon range).
    for u, v in [(320.0, 240.0), (60.0, 440.0)]:
        console.click_frame(u, v)
    assert console.wait_check() == "unreachable"
    text = page.locator("#check-summary").inner_text()
    assert "reachable" in text and ":" in text
    check = page.evaluate("() => window.octscan.view.check")
    bad = [s for s in check["stretches"] if not s["reachable"]]
    assert bad and all(s["reason"] for s in bad)
    assert bad[0]["reason"] in text
    console.screenshot("path-check-unreachable")


def test_a_stalled_scan_says_why_and_home_brings_the_robot_back(console: ConsolePage) -> None:
    console.open()
    page = console.page
    # From the start pose: the module's earlier scans left the camera where they ended, and from
    # there a fresh clone's run saw this path stall on the orientation, not the camera's range.
    page.wait_for_selector("#btn-home:enabled", timeout=PAGE_WAIT_MS)
    console.home()
    page.click("#tool-points")
    # From the centre far to the left: the camera reaches its range (q_x = -30 mm) midway.
    for u, v in [(320.0, 240.0), (100.0, 240.0)]:
        console.click_frame(u, v)
    assert console.wait_check() == "unreachable"
    page.click("#btn-start")
    # Partly reachable: the console asks once (issue 17); yes scans it anyway, to its stall.
    page.wait_for_selector("#partial-confirm[open]", timeout=PAGE_WAIT_MS)
    page.click("#partial-yes")
    console.wait_mode("stalled", timeout_s=60)
    scan = console.demo.api("api/scans")[-1]
    # Midway the camera is at its range; what the stall names there is the controller's
    # (control/holding_back.py): the joint limit when its bound is active in the QP's last
    # steps, else the threshold it could not meet; fresh clones' runs saw both, from Home too.
    assert scan["state"] == "stalled", scan
    causes = ("joint limit", "orientation not reached", "image position not reached")
    assert any(c in scan["reason"] for c in causes), scan
    page.wait_for_function(
        "() => document.querySelector('#why').textContent.includes('Home goes back')",
        timeout=PAGE_WAIT_MS,
    )
    console.screenshot("stalled")
    assert page.locator("#btn-home").is_enabled()
    home = console.home()
    assert home["state"] == "done" and home["steps"] > 10, home
    q = console.demo.api("api/status")["telemetry"]["q"]
    assert abs(q[3]) < 0.2 and abs(q[4]) < 0.2, q  # the camera back at the start (0, 0)


def test_estop_stops_the_robot_and_latches_until_reset(console: ConsolePage) -> None:
    console.open()
    console.draw_polyline()
    console.wait_check()
    page = console.page
    console.start()
    console.wait_mode("positioning", "tracking", timeout_s=20)
    # The button's own handler at once: Playwright's click first waits for two alike animation
    # frames, and on a slow run the scan was done before the E-stop came.
    page.locator("#btn-estop").dispatch_event("click")
    console.wait_mode("fault", timeout_s=5)
    status = console.demo.api("api/status")
    assert status["estop_engaged"]
    deadline = time.monotonic() + 5
    while console.demo.api("api/status")["bridge"]["state"] != 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert console.demo.api("api/status")["bridge"]["state"] == 2  # the bridge's E-stop
    scan = console.demo.api("api/scans")[-1]
    assert scan["state"] == "fault" and "E-stop" in scan["reason"]
    assert not page.locator("#btn-start").is_enabled()
    assert page.locator("#btn-estop-reset").is_visible()
    console.screenshot("estop")
    # The handler, as for the E-stop: beside a CPU-heavy job a click's wait for two alike
    # animation frames once ran out of its 30 s (the page drew about one frame a second).
    page.locator("#btn-estop-reset").dispatch_event("click")
    page.wait_for_function("() => document.body.dataset.estop === 'false'", timeout=PAGE_WAIT_MS)
    page.wait_for_function(
        "() => !document.querySelector('#btn-start').disabled", timeout=PAGE_WAIT_MS
    )


def _fits_and_streams(console: ConsolePage, width: int, height: int) -> None:
    page = console.page
    estop = page.locator("#btn-estop").bounding_box()
    assert estop["x"] + estop["width"] <= width and estop["y"] + estop["height"] <= height
    for sel in ("#endoscope", "#bscan-polar", "#bscan-cart", "#plots", "#viewer-box", "#btn-start"):
        box = page.locator(sel).bounding_box()
        assert box and box["width"] > 50, sel
        assert box["x"] >= 0 and box["x"] + box["width"] <= width + 1, sel
    endoscope = page.locator("#endoscope").bounding_box()
    assert endoscope["y"] + endoscope["height"] <= height  # the whole view without scrolling
    assert page.evaluate("() => document.documentElement.scrollWidth") <= width
    # Frames and B-scans keep coming while the telemetry updates; the browser's rate is shown.
    # (A count of frames in 2 s would measure the machine: beside a CPU-heavy job the page drew
    # 9. Waited for instead; the frame rate is bench/bench_console.py's.)
    before = console.stats()
    page.wait_for_function(
        f"() => window.octscan.stats().frames >= {before['frames'] + 10}"
        f" && window.octscan.stats().telemetry > {before['telemetry']}",
        timeout=30000,
    )
    assert float(page.locator("#fps").get_attribute("data-fps")) > 0
    assert "fps" in page.locator("#bscan-fps").inner_text()
    console.screenshot(f"operate-{width}x{height}")


def test_the_page_fits_and_streams_at_both_sizes(console: ConsolePage) -> None:
    """1280x800, then the same page resized to 1920x1080; the 3D view at the second."""
    console.open()
    page = console.page
    for width, height in SIZES:
        page.set_viewport_size({"width": width, "height": height})
        page.evaluate(
            "() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))"
        )
        _fits_and_streams(console, width, height)
    # The 3D view (viser) embedded: loaded at once with a GPU, on "Show 3D" without one.
    viewer_url = console.demo.api("api/viewer")["url"]
    if not page.locator("#viewer").is_visible():
        page.click("#btn-3d")
    page.wait_for_function(
        f"() => document.querySelector('#viewer').src.startsWith({viewer_url!r})",
        timeout=PAGE_WAIT_MS,
    )
    frame = page.frame_locator("#viewer")
    frame.locator("canvas").first.wait_for(timeout=2 * PAGE_WAIT_MS)  # software WebGL
    assert page.locator("#viewer").bounding_box()["width"] > 200
    # Hidden again by the button's own handler: Playwright's click waits for two alike animation
    # frames first, 8 s here with software WebGL drawing the 3D view.
    page.locator("#btn-3d").dispatch_event("click")
    page.wait_for_function("() => !document.querySelector('#viewer').checkVisibility()")


def test_engineer_tab_shows_health_streams_log_and_reports(console: ConsolePage) -> None:
    console.open()
    page = console.page
    if not [s for s in console.demo.api("api/scans") if s["steps"] > 0]:
        console.draw_polyline()  # this test alone: a scan of its own
        console.wait_check()
        console.start()
        console.wait_mode("positioning", "tracking", timeout_s=20)
        console.wait_mode("done", "aborted", "fault", timeout_s=60)
    page.click("#tab-engineer")
    page.wait_for_selector("[data-testid='bridge-health']", timeout=PAGE_WAIT_MS)
    page.wait_for_function(
        "() => document.querySelector(\"[data-testid='stream-table']\")"
        "?.innerText.includes('bscan')",
        timeout=PAGE_WAIT_MS,
    )
    health = page.locator("[data-testid='bridge-health']").inner_text()
    assert "alive" in health.lower()
    page.wait_for_function(
        "() => document.querySelector(\"[data-testid='event-log']\")?.innerText.includes('scan')",
        timeout=PAGE_WAIT_MS,
    )
    scans = page.locator("[data-testid='scan-list']")
    scans.locator("a", has_text="report").first.wait_for(timeout=PAGE_WAIT_MS)
    href = scans.locator("a", has_text="report").first.get_attribute("href")
    r = page.request.get(console.demo.url + str(href))  # with the console's login cookie
    assert r.status == 200 and b"<html" in r.body()[:2000].lower()
    console.screenshot("engineer")
    page.click("#tab-operate")
    assert page.locator("#endoscope").is_visible()


def test_the_demo_link_logs_in_and_without_it_the_console_asks_for_a_token(
    console: ConsolePage,
) -> None:
    demo = console.demo
    log = demo.log.read_text()
    assert f"#token={demo.token}" in log  # printed once, in the console's link
    assert (demo.config_home / "octscan" / "token").stat().st_mode & 0o077 == 0  # owner only
    page = console.page
    # No token, no cookie: the login form (the 401s it meets are expected, not errors).
    page.goto(demo.url)
    console.expected.append("status of 401")  # what the browser logs for a refused token
    page.wait_for_selector("#login:not([hidden])", timeout=PAGE_WAIT_MS)
    page.fill("#login-token", "not-a-token")
    page.click("#btn-login")
    page.wait_for_function("() => document.querySelector('#login-error').textContent.length > 0")
    page.fill("#login-token", demo.token)
    page.click("#btn-login")
    page.wait_for_selector("#login", state="hidden", timeout=PAGE_WAIT_MS)
    page.wait_for_function("() => window.octscan && window.octscan.stats().frames > 3",
                           timeout=20000)  # fmt: skip
    assert page.locator("#lease").get_attribute("data-lease") in ("you", "free")


def test_a_viewer_sees_the_scan_but_cannot_start_it(console: ConsolePage) -> None:
    env = {**os.environ, "XDG_CONFIG_HOME": str(console.demo.config_home)}
    out = subprocess.run(
        [sys.executable, "-m", "octscan", "token", "add", "a viewer", "--role", "viewer"],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    console.open(out.stdout.strip())
    page = console.page
    assert page.locator("#btn-control").is_hidden()
    console.draw_polyline()
    page.wait_for_function(
        "() => document.querySelector('#check-summary').textContent.includes('viewer')"
    )
    assert not page.locator("#btn-start").is_enabled()
    assert page.locator("#btn-estop").is_enabled()  # anyone may stop the robot


def test_a_latched_bridge_fault_blocks_start_until_an_operator_acknowledges(
    console: ConsolePage,
) -> None:
    """Commands that stop while the robot is commanded latch the bridge (protocol minor 1).

    A stray command from another session (this test's) commands the twin, then nothing does:
    300 ms later the twin latches command_timeout, and the console offers the acknowledgement.
    """
    import re

    import numpy as np

    from octscan.bridge import keys
    from octscan.bridge import messages as msg
    from octscan.bridge.pki import TlsFiles
    from octscan.bridge.transport import SessionSettings, StreamCache, TypedPublisher, open_session

    console.open()
    page = console.page
    found = re.search(r"the digital twin on (\S+) \(this run's certificates in (\S+)\)",
                      console.demo.log.read_text())  # fmt: skip
    assert found, "the demo's log names no twin endpoint"
    # The run's bus takes only its own certificates: this test's session uses the controller's.
    tls = TlsFiles.of(found.group(2), "controller")
    session = open_session(SessionSettings(connect=(found.group(1),), tls=tls))
    try:
        joints = StreamCache(session, "twin", keys.STATE_JOINTS, msg.JointState)
        state = joints.wait_for_next(5.0)
        assert state is not None
        TypedPublisher[msg.JointCommand](session, "twin", keys.CMD_JOINTS).publish(
            msg.JointCommand(position=np.asarray(state.position), velocity_limit=np.zeros(5))
        )
        page.wait_for_function("() => document.body.dataset.latched === 'command_timeout'",
                               timeout=PAGE_WAIT_MS)  # fmt: skip
        ack = page.locator("#btn-ack")
        assert ack.is_visible() and ack.text_content() == "Acknowledge command_timeout"
        assert "fault latched" in (page.locator("#why").text_content() or "")
        console.draw_polyline()
        console.wait_check()
        assert not page.locator("#btn-start").is_enabled()
        console.screenshot("fault_latched")
        ack.click()
        page.wait_for_function("() => document.body.dataset.latched === ''", timeout=PAGE_WAIT_MS)
        page.wait_for_function("() => !document.querySelector('#btn-start').disabled",
                               timeout=PAGE_WAIT_MS)  # fmt: skip
        assert not ack.is_visible()
        events = [e["text"] for e in console.demo.api("api/events")]
        assert any(t.startswith("acknowledged by") and "command_timeout" in t for t in events)
    finally:
        session.close()
