"""The dead-man in Chromium: the console's enable signal and what stops it.

A module of its own, so its demo starts with the robot where the twin puts it: the scans of
tests/console/test_console.py leave it wherever their paths took it, at times against joint
limits where no scan can start (a scan refused there is not what this test is about).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tests.console.conftest import ConsolePage, Demo


DEMO_SETTINGS = ("path.bscan_spacing_mm=0.125",)
"""Twice the B-scans of the other console tests' demo: scans of about 40 s, not 20. Beside a
CPU-heavy job the page's own steps (the badge showing tracking, the busy task, the hide) took
long enough that a 9 s scan was done before its hidden page could pause it."""

FREEZE_JS = "ms => { const t = performance.now(); while (performance.now() - t < ms) {} }"
"""Keeps the page's main thread busy for ``ms``: no timer, drawing or message handler runs."""

HIDE_JS = """() => {
  Object.defineProperty(document, "hidden", { configurable: true, get: () => true });
  document.dispatchEvent(new Event("visibilitychange"));
}"""
"""What the browser does when the operator switches tabs, as far as the page can tell."""


def _enable_pauses(demo: Demo, since: int) -> list[str]:
    return [e["text"] for e in demo.api(f"api/events?since={since}")
            if "enable signal stopped" in e["text"]]  # fmt: skip


def test_a_busy_page_keeps_its_scan_running_and_a_frozen_one_pauses_it(
    console: ConsolePage,
) -> None:
    """The enable signal leaves from a worker: a main-thread task longer than the service's
    enable timeout (the tests' 3 s) pauses nothing; a page frozen past its stall bound (5 s)
    pauses, and so does a hidden one."""
    demo = console.demo
    console.open()
    console.draw_polyline()
    console.wait_check()
    page = console.page
    since = demo.api("api/events?since=0")[-1]["n"]
    # The frozen page on the first scan, the busy one and the hidden one on the second (a fresh
    # clone's run saw a single scan end before its busy task and its freeze were both over).
    lease = demo.api("api/lease")
    timeout_s, stall_s = float(lease["enable_timeout_s"]), float(lease["page_stall_s"])
    console.start()
    console.wait_mode("positioning", "tracking", timeout_s=30)
    page.evaluate(FREEZE_JS, 1000 * (stall_s + timeout_s) + 1500)  # frozen: past the
    # stall bound and the enable timeout after it
    deadline = time.monotonic() + timeout_s + 5
    while not _enable_pauses(demo, since):
        assert time.monotonic() < deadline, (
            f"a frozen page did not pause its scan: {demo.api('api/status')['scan']}, events "
            f"{[e['text'] for e in demo.api(f'api/events?since={since}')]}"
        )
        time.sleep(0.05)
    assert demo.api("api/status")["scan"]["state"] == "paused"
    demo.post("api/scan/abort")
    console.wait_mode("aborted", "done", timeout_s=20)
    # Home first: from wherever the first scan left the camera the path may be out of reach
    # (a CI run saw the second scan stall at k = 0 on q_x min before the page was hidden).
    page.wait_for_selector("#btn-home:enabled", timeout=20000)
    assert console.home()["state"] == "done"
    # Start waits for the check of the path on the tissue from the pose Home left (issue 17):
    # up to its budget (service.path_check_budget_s) on a loaded host.
    page.wait_for_selector("#btn-start:enabled", timeout=60000)
    console.start()
    console.wait_mode("tracking", "positioning", timeout_s=30)
    t0 = time.monotonic()
    busy_ms = 1000 * timeout_s + 300  # a long task, past the enable timeout
    assert busy_ms < 1000 * stall_s, "the busy task must end within the page's stall bound"
    page.evaluate(FREEZE_JS, busy_ms)
    assert time.monotonic() - t0 >= busy_ms / 1000
    time.sleep(0.3)  # what the service would have done by now
    assert len(_enable_pauses(demo, since)) == 1, "a busy page paused its scan"
    state = demo.api("api/status")["scan"]["state"]
    assert state in ("positioning", "tracking"), f"the scan ended before the page hid: {state}"
    # A hidden page stops the signal at once (its worker's timers would not slow down).
    page.evaluate(HIDE_JS)
    deadline = time.monotonic() + timeout_s + 5
    while len(_enable_pauses(demo, since)) < 2:
        assert time.monotonic() < deadline, (
            f"a hidden page did not pause its scan: {demo.api('api/status')['scan']}, events "
            f"{[e['text'] for e in demo.api(f'api/events?since={since}')]}"
        )
        time.sleep(0.05)
