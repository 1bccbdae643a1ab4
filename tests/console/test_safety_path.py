"""The console's safety-relevant state and the path on the tissue (issue 17), in Chromium.

The E-stop shown engaged at once (measured in the page), Start held until the scan's final
state and the reset, the same tissue path rescanned after an E-stop with the camera moved, the
confirm of a partly reachable path and the refusal of an unreachable one, points outside the
visibility rectangle marked while drawing, the check's labels without overlaps.
"""

from __future__ import annotations

import time
import urllib.request
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from console_scans import FINAL, settle

from octscan.controller.recording import read_recording

if TYPE_CHECKING:
    from tests.console.conftest import ConsolePage, Demo

PAGE_WAIT_MS = 30000
"""A bound on a condition (a busy 2-core host), not a latency: those are bench/'s."""
ESTOP_SHOWN_MS = 500.0
"""A loose bound on the click to the DOM saying engaged (the same task). The issue's figure,
100 ms at p99, is bench/bench_estop_console.py's target with its figures in docs/console.md; a
fresh clone's run on a slow host (the page's 100 ms timers running 230 ms apart at the median)
measured 161 ms here."""


@pytest.fixture(autouse=True)
def idle_between_tests(demo: Demo) -> Any:
    """Each test starts with no scan running and the E-stop released."""
    yield
    settle(demo)


def _scan_path_c0(demo: Demo, scan_id: str, tmp: Path) -> np.ndarray:
    """The path a scan ran (its recording's /path: F_c0 [mm])."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        summary = demo.api(f"api/scans/{scan_id}")
        if summary["state"] in FINAL and summary["report"] != "pending":
            break
        time.sleep(0.2)
    req = urllib.request.Request(demo.url + f"api/scans/{scan_id}/recording",
                                 headers={"authorization": f"Bearer {demo.token}"})  # fmt: skip
    out = tmp / f"{scan_id}.mcap"
    with urllib.request.urlopen(req, timeout=30) as r:
        out.write_bytes(r.read())
    path = next(m.json() for m in read_recording(out) if m.topic == "/path")
    return np.asarray(path["axis_c0_mm"], dtype=float)


def _start(console: ConsolePage) -> None:
    """Click Start; a partly reachable path's confirm answered yes."""
    page = console.page
    page.click("#btn-start")
    page.wait_for_function(
        "() => document.querySelector('#partial-confirm')?.open"
        " || !['idle', 'done', 'aborted', 'stalled'].includes("
        "document.querySelector('#mode').dataset.mode)"
        " || window.octscan.flow().committed",
        timeout=PAGE_WAIT_MS,
    )
    if page.evaluate("() => Boolean(document.querySelector('#partial-confirm')?.open)"):
        page.click("#partial-yes")


def test_estop_shown_at_once_start_held_until_reset_and_the_same_tissue_path_rescanned(
    console: ConsolePage, browser: Any, tmp_path: Path
) -> None:
    demo = console.demo
    console.open()
    # A second console, watching: it learns of the E-stop from the bridge's status.
    other_context = browser.new_context(viewport={"width": 1280, "height": 800})
    other = type(console)(other_context.new_page(), demo)
    try:
        other.open()
        console.draw_polyline()
        page = console.page
        # ok, or (a check past its budget on a loaded host) partly: Start asks, yes scans it.
        verdict = console.wait_check()
        assert verdict in ("ok", "unreachable"), page.locator("#check-summary").inner_text()
        requests: list[str] = []
        page.on("request", lambda r: requests.append(f"{r.method} {r.url.split('/api/')[-1]}")
                if "/api/" in r.url else None)  # fmt: skip
        q_first = demo.api("api/status")["telemetry"]["q"]
        _start(console)
        console.wait_mode("tracking", timeout_s=30)
        first_id = demo.api("api/status")["scan"]["id"]
        assert console.drawn() == []  # the drawing is now the path on the tissue
        # The click and what the page shows, timed in the page; every mode shown after it.
        page.evaluate("""() => {
          const b = document.querySelector('#btn-estop');
          const mode = document.querySelector('#mode');
          const start = document.querySelector('#btn-start');
          window.afterClick = {modes: [], shown: null, startEnabled: []};
          new MutationObserver(() => {
            window.afterClick.modes.push(mode.dataset.mode);
            if (window.afterClick.shown === null && mode.dataset.mode === 'fault'
                && b.dataset.engaged === 'true') window.afterClick.shown = performance.now();
          }).observe(mode, {attributes: true, attributeFilter: ['data-mode']});
          new MutationObserver(() => {
            if (!start.disabled) window.afterClick.startEnabled.push(
              [mode.dataset.mode, document.body.dataset.estop]);
          }).observe(start, {attributes: true, attributeFilter: ['disabled']});
          window.afterClick.t0 = performance.now();
          b.click();
        }""")
        page.wait_for_function("() => window.__octscanEstop.answered_ms !== null",
                               timeout=PAGE_WAIT_MS)  # fmt: skip
        shown = page.evaluate("() => window.afterClick.shown - window.afterClick.t0")
        times = page.evaluate("() => window.__octscanEstop")
        answered_ms = times["answered_ms"] - times["clicked_ms"]
        painted_ms = times["painted_ms"] - times["clicked_ms"]
        print(f"E-stop: shown {shown:.1f} ms, painted {painted_ms:.1f} ms, "
              f"answered {answered_ms:.1f} ms after the click")  # fmt: skip
        assert shown <= ESTOP_SHOWN_MS, shown
        assert page.locator("#btn-estop").get_attribute("data-engaged") == "true"
        assert page.locator("#btn-estop").text_content() == "E-STOPPED"
        # The watching console: from the telemetry (the bridge's status).
        other.page.wait_for_function(
            "() => document.querySelector('#btn-estop').dataset.engaged === 'true'",
            timeout=PAGE_WAIT_MS,
        )
        seen = other.page.evaluate("() => window.__octscanEstopSeen.telemetry_epoch_ms")
        print(f"E-stop on the other console: {seen - times['clicked_epoch_ms']:.0f} ms")
        assert other.mode() == "fault"
        # Frozen: the progress stays, the badge never says tracking or moving again.
        progress = page.locator("#progress-text").text_content()
        page.wait_for_timeout(800)
        assert page.locator("#progress-text").text_content() == progress
        modes = page.evaluate("() => window.afterClick.modes")
        assert not set(modes) & {"starting", "positioning", "tracking", "paused"}, modes
        assert "moving" not in (page.locator("#why").text_content() or "").replace("not moving", "")
        assert not page.locator("#btn-start").is_enabled()
        # The scan ends in fault; Start stays disabled until the reset, and never enables
        # while the badge says fault or the E-stop is engaged.
        deadline = time.monotonic() + 20
        while demo.api(f"api/scans/{first_id}")["state"] not in FINAL:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        page.wait_for_timeout(300)
        assert not page.locator("#btn-start").is_enabled()
        assert page.locator("#btn-start").get_attribute("data-reason").startswith("the E-stop")
        q_stopped = demo.api("api/status")["telemetry"]["q"]
        moved_mm = float(np.hypot(q_stopped[3] - q_first[3], q_stopped[4] - q_first[4]))
        page.click("#btn-estop-reset")
        page.wait_for_function("() => !document.querySelector('#btn-start').disabled",
                               timeout=PAGE_WAIT_MS)  # fmt: skip
        enabled_as = page.evaluate("() => window.afterClick.startEnabled")
        assert enabled_as and all(m != "fault" and e == "false" for m, e in enabled_as), enabled_as
        # The path where it lies now, from the service: not the drawn pixels.
        tissue = demo.api("api/path")
        now_px = np.asarray(tissue["current_px"])
        overlay = np.asarray(page.evaluate("() => window.octscan.view.overlay.path_px"))
        assert now_px.shape == overlay.shape
        assert np.abs(now_px - overlay).max() < 2.0
        # Start again: the same tissue path (no pixels sent again), from the moved camera.
        requests.clear()
        _start(console)
        console.wait_mode("positioning", "tracking", *FINAL, timeout_s=30)
        assert not any(r.startswith("POST path") and "check" not in r for r in requests), requests
        second_id = demo.api("api/scans")[-1]["id"]
        assert second_id != first_id
        if demo.api("api/status")["scan"]["state"] not in FINAL:
            demo.post("api/scan/abort")
        first = _scan_path_c0(demo, first_id, tmp_path)
        second = _scan_path_c0(demo, second_id, tmp_path)
        print(f"camera moved {moved_mm:.2f} mm between the scans; paths {len(first)} and "
              f"{len(second)} points")  # fmt: skip
        assert moved_mm > 0.3, moved_mm  # the camera moved: the old pixels lie elsewhere now
        assert first.shape == second.shape
        apart_mm = float(np.linalg.norm(first - second, axis=1).max())
        print(f"the two scans' paths in F_c0 at most {apart_mm:.4f} mm apart")
        assert apart_mm <= 0.1, apart_mm
    finally:
        other_context.close()
        assert other.errors == [], other.errors


def test_a_partly_reachable_path_asks_once_and_an_unreachable_one_is_refused(
    console: ConsolePage,
) -> None:
    console.open()
    page = console.page
    page.click("#tool-points")
    # From the centre far to the left: the camera reaches its range (q_x = -30 mm) midway.
    for u, v in [(320.0, 240.0), (100.0, 240.0)]:
        console.click_frame(u, v)
    assert console.wait_check() == "unreachable"
    check = page.evaluate("() => window.octscan.view.check")
    pct = round(check["reachable_fraction"] * 100)
    assert 0 < pct < 100, pct
    scans_before = len(console.demo.api("api/scans"))
    page.click("#btn-start")
    page.wait_for_selector("#partial-confirm[open]", timeout=PAGE_WAIT_MS)
    question = page.locator("#partial-question").text_content() or ""
    bad = [s for s in check["stretches"] if not s["reachable"]]
    assert question.startswith(f"Scan the reachable {pct} %?"), question
    assert bad[0]["reason"] in question and f"{bad[0]['first']}–" in question, question
    page.click("#partial-cancel")
    page.wait_for_timeout(500)
    assert len(console.demo.api("api/scans")) == scans_before  # Cancel: nothing started
    # The one-line summary, the list under "details".
    assert page.locator("#check-summary .check-line").count() == 1
    assert page.locator("#check-summary details summary").text_content() == "details"
    console.screenshot("partial-confirm-cancelled")

    # Nothing reachable: Start refused with the reason shown.
    page.click("#btn-clear")
    for u, v in [(8.0, 472.0), (30.0, 470.0)]:
        console.click_frame(u, v)
    console.wait_check()
    page.wait_for_function("() => window.octscan.view.check !== null", timeout=PAGE_WAIT_MS)
    fraction = page.evaluate("() => window.octscan.view.check.reachable_fraction")
    if fraction > 0:
        pytest.fail(f"the corner path was {fraction:.0%} reachable: pick another for the 0 % case")
    assert not page.locator("#btn-start").is_enabled()
    reason = page.locator("#btn-start").get_attribute("data-reason") or ""
    assert "0 %" in reason, reason
    assert "Start refused" in (page.locator("#check-summary").inner_text())


def test_points_outside_the_visibility_rectangle_are_marked_and_labels_never_overlap(
    console: ConsolePage,
) -> None:
    console.open()
    page = console.page
    rect = page.evaluate("() => window.octscan.editor.rect")
    page.click("#tool-points")
    # A zigzag of short segments towards a corner: many labels in little room.
    zigzag = [(320.0, 240.0), (260.0, 300.0), (220.0, 250.0), (170.0, 330.0), (130.0, 290.0),
              (90.0, 380.0), (60.0, 350.0), (30.0, 440.0)]  # fmt: skip
    for u, v in zigzag:
        console.click_frame(u, v)
    outside = [i for i, (u, v) in enumerate(zigzag)
               if not (rect[0] <= u <= rect[2] and rect[1] <= v <= rect[3])]  # fmt: skip
    assert outside, "the test's path must leave the visibility rectangle"
    # Marked at once, before the check answers (client side).
    assert page.locator("#endoscope").get_attribute("data-outside") == str(len(outside))
    console.wait_check()
    page.wait_for_function(
        "() => window.__octscanLabels && window.__octscanLabels.labels.length > 0",
        timeout=PAGE_WAIT_MS,
    )
    placed = page.evaluate("() => window.__octscanLabels")
    labels = placed["labels"]
    assert len(labels) == len(zigzag) - 1  # one per drawn segment
    w, h = placed["width_px"], placed["height_px"]
    for a in labels:
        assert a["free"], a
        assert a["x"] >= 0 and a["y"] >= 0 and a["x"] + a["w"] <= w and a["y"] + a["h"] <= h, a
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            apart = (a["x"] + a["w"] <= b["x"] or b["x"] + b["w"] <= a["x"]
                     or a["y"] + a["h"] <= b["y"] or b["y"] + b["h"] <= a["y"])  # fmt: skip
            assert apart, (a, b)
    assert "outside the visibility rectangle" in page.locator("#check-summary").inner_text()
    console.screenshot("check-labels")
