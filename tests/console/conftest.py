"""The console in a real browser: `octscan demo` (the twin and the service) and Debian's chromium.

One demo for the module's tests, as a README user starts it; Playwright drives chromium at
loopback. No test here downloads a browser: scripts/browser.sh installs Debian's chromium and
``OCTSCAN_CHROMIUM`` names it. Every page fails its test on a console error or an uncaught
exception.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from octscan.processes import free_loopback_port, stop_process
from octscan.service.app import console_dir

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORTS = {"1280x800": (1280, 800), "1920x1080": (1920, 1080)}
SCREENSHOTS = Path(os.environ.get("OCTSCAN_SCREENSHOTS", "out/console"))


def chromium_path() -> str:
    path = os.environ.get("OCTSCAN_CHROMIUM", "/usr/bin/chromium")
    if not Path(path).is_file():
        pytest.fail(f"no chromium at {path}: scripts/browser.sh installs Debian's")
    return path


class Demo:
    """A running `octscan demo`: its URL and its log."""

    def __init__(self, url: str, process: subprocess.Popen[bytes], log: Path, config_home: Path):
        self.url = url
        self.process = process
        self.log = log
        self.config_home = config_home
        self.token = ""
        """The operator token `octscan demo` made for the (temporary) local user."""

    def _headers(self) -> dict[str, str]:
        return {"content-type": "application/json", "authorization": f"Bearer {self.token}"}

    def api(self, path: str) -> Any:
        req = urllib.request.Request(self.url + path, headers=self._headers())
        with urllib.request.urlopen(req, timeout=5) as r:
            return json.loads(r.read())

    def post(self, path: str, body: Any = None, method: str = "POST") -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers=self._headers())  # fmt: skip
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())


ENABLE_TIMEOUT_S = 3.0
"""The console tests' dead-man timeout (``service.auth.enable_timeout_s``)."""
PAGE_STALL_S = 5.0
"""The console tests' page stall bound (``service.auth.page_stall_s``)."""


@pytest.fixture(scope="module")
def demo(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Demo]:
    """`octscan demo` on free loopback ports with its recordings in a temporary folder.

    A module's ``DEMO_SETTINGS`` (``key=value`` strings) are set after the defaults below.
    """
    if not (console_dir(None) / "index.html").is_file():
        pytest.fail("the console is not built: scripts/test.sh builds it (scripts/console.sh)")
    tmp = tmp_path_factory.mktemp("demo")
    port, viser = free_loopback_port(), free_loopback_port()
    log = tmp / "demo.log"
    cmd = [sys.executable, "-m", "octscan", "demo", "--port", str(port),
           "--set", f"service.viser_port={viser}",
           # The default's points 1 mm apart, and B-scans 0.25 mm apart (sub-points, as the
           # default's 0.1 mm makes them): scans that last long enough (about 20 s on the test's
           # polyline at 25 Hz, below) for a busy machine's browser, below the service's
           # real-time threads, to pause, watch or E-stop them mid-way, with checks of the
           # default's cost. The path check takes one step per point, not per sub-point
           # (scan/path_check.py): with the points themselves 0.25 mm apart, as before, each
           # check cost four times as much and on a slow host a drawing's checks outlasted the
           # page's waits.
           "--set", "path.spacing_mm=1.0",
           "--set", "path.bscan_spacing_mm=0.25",
           # The camera at 15 Hz, not 30: in model mode its frames are only shown, and its
           # renders run above the browser (the twin's niceness). On two cores the demo took all
           # but a third of a core from the page, whose every wait then ran 2-3 times longer
           # beside a CPU-heavy job. The console's frame rate at 30 Hz: bench/bench_console.py.
           "--set", "twin.camera_rate_hz=15",
           # The loop at 25 Hz, not 50 (the B-scans clock it), and the twin's joint loop at its
           # floor of 200 Hz: on a slow host the twin (55-68 % of a core, most of it the B-scans'
           # synthesis), the controller (35-43 %) and the web process (~30 %), all above the
           # browser, left its page 16-23 %: a 10 s scan was over before the page had shown it
           # tracking. These tests are about the console; the loop's rate is tests/service's.
           "--set", "twin.oct_rate_hz=25",
           "--set", "twin.joint_rate_hz=200",
           # 30 s, not the default's 1.5 s: beside a busy job the budget ran out and the console
           # said "not checked" where these tests expect a verdict (the budget itself:
           # tests/service, bench/bench_path_check_load.py); at 10 s a slow fresh clone's run saw
           # the path's end "not checked" and the confirm taking the short reachable part.
           "--set", "service.path_check_budget_s=30",
           # The dead-man at 3 s, not 0.5, and the page's stall bound at 5 s, not 2: on a slow
           # host (a CI run's suite 1631 s where others took 1016 s) the page's main thread, an
           # ordinary thread below the service's real-time ones, ran a 100 ms timer with gaps of
           # up to 4.1 s and its worker's signal arrived up to 2.4 s apart: at 1.5 s and 2 s the
           # scans paused under the tests (docs/console.md). The dead-man test's figures are
           # relative to both (tests/console/test_dead_man.py).
           "--set", f"service.auth.enable_timeout_s={ENABLE_TIMEOUT_S}",
           "--set", f"service.auth.page_stall_s={PAGE_STALL_S}",
           "--set", f"service.recordings_dir={json.dumps(str(tmp / 'scans'))}"]  # fmt: skip
    for setting in getattr(request.module, "DEMO_SETTINGS", ()):
        cmd += ["--set", setting]
    # The demo's local user lives in the test's folder: its token file, its tokens.
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    with log.open("wb") as out:
        process = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
    url = f"http://127.0.0.1:{port}/"
    d = Demo(url, process, log, tmp / "config")
    token_file = tmp / "config" / "octscan" / "token"
    try:
        # 180 s, not 60: at a load of 30-40 on two cores (several demos and a CI run beside),
        # the twin was first seen after more than a minute.
        deadline = time.monotonic() + 180
        while True:
            if process.poll() is not None:
                pytest.fail(f"octscan demo exited: {log.read_text()[-2000:]}")
            try:
                d.token = token_file.read_text().strip() if token_file.is_file() else ""
                s = d.api("api/status")
                if s["bridge"]["alive"] and (s["telemetry"] or {}).get("q") is not None:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"octscan demo never saw its twin: {log.read_text()[-2000:]}")
            time.sleep(0.2)
        yield d
    finally:
        stop_process(process)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


class ConsolePage:
    """A page on the console, with the console errors it logged."""

    polyline = [(200.0, 300.0), (320.0, 200.0), (450.0, 280.0)]
    """The tests' path: three points clicked on the endoscope view (frame pixels)."""

    def __init__(self, page: Any, demo: Demo) -> None:
        self.page = page
        self.demo = demo
        self.errors: list[str] = []
        self.expected: list[str] = []
        """Console messages a test expects (e.g. the 401s a login page meets)."""
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))

    def open(self, token: str | None = None) -> None:
        """The console, logged in by the link `octscan demo` prints (the token in the fragment)."""
        self.page.goto(f"{self.demo.url}#token={token or self.demo.token}")
        self.page.wait_for_function("() => window.octscan && window.octscan.stats().frames > 3",
                                    timeout=20000)  # fmt: skip

    def stats(self) -> dict[str, Any]:
        return dict(self.page.evaluate("() => window.octscan.stats()"))

    def frame_to_page(self, u_px: float, v_px: float) -> tuple[float, float]:
        """Page coordinates of a pixel of the endoscope frame (the canvas scales it)."""
        box = self.page.locator("#endoscope").bounding_box()
        w, h = self.page.evaluate(
            "() => [window.octscan.editor.width_px, window.octscan.editor.height_px]"
        )
        return box["x"] + u_px * box["width"] / w, box["y"] + v_px * box["height"] / h

    def click_frame(self, u_px: float, v_px: float, button: str = "left") -> None:
        x, y = self.frame_to_page(u_px, v_px)
        self.page.mouse.click(x, y, button=button)

    def draw_polyline(self) -> None:
        """Click ``polyline`` on the endoscope view with the Points tool."""
        self.page.click("#tool-points")
        for u, v in self.polyline:
            self.click_frame(u, v)
        assert len(self.drawn()) == len(self.polyline)

    def wait_check(self, timeout_ms: float = 120000) -> str:
        """Wait for the path check's verdict: ok, unreachable or error.

        Up to two of the checks' budgets (``service.path_check_budget_s``, 30 s) and their
        margin: the page checks one drawing at a time, and on a slow host the check of a drawing
        still in progress can take its whole budget before the last one's starts.
        """
        self.page.wait_for_function(
            "() => ['ok', 'unreachable', 'error'].includes("
            "document.querySelector('#check-summary').dataset.state)",
            timeout=timeout_ms,
        )
        return str(self.page.locator("#check-summary").get_attribute("data-state"))

    def start(self, timeout_ms: float = 30000) -> None:
        """Click Start; a partly reachable path's confirm (issue 17) answered yes.

        On a loaded host the check may run out of its budget: the points it did not check count
        as out of reach, and Start asks.
        """
        self.page.click("#btn-start")
        self.page.wait_for_function(
            "() => document.querySelector('#partial-confirm')?.open"
            " || window.octscan.flow().committed",
            timeout=timeout_ms,
        )
        if self.page.evaluate("() => Boolean(document.querySelector('#partial-confirm')?.open)"):
            self.page.click("#partial-yes")

    def home(self, timeout_s: float = 60.0) -> dict[str, Any]:
        """Click Home and wait for that motion home to end; its final status."""
        clicked_s = time.time()
        self.page.click("#btn-home")
        deadline = time.monotonic() + timeout_s
        home = None
        while time.monotonic() < deadline:
            home = self.demo.api("api/status")["home"]
            ended = home and home["state"] in ("done", "stopped")
            if ended and home["started_at_s"] >= clicked_s - 1:
                return dict(home)
            self.page.wait_for_timeout(100)
        raise AssertionError(f"the motion home did not end within {timeout_s} s: {home}")

    def drawn(self) -> list[list[float]]:
        return list(self.page.evaluate("() => window.octscan.editor.points"))

    def mode(self) -> str:
        return str(self.page.locator("#mode").get_attribute("data-mode"))

    def wait_mode(self, *modes: str, timeout_s: float = 60.0) -> list[str]:
        """Poll the mode badge until it shows one of ``modes``; the modes seen on the way."""
        seen: list[str] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.mode()
            if not seen or seen[-1] != m:
                seen.append(m)
            if m in modes:
                return seen
            self.page.wait_for_timeout(40)
        t = self.demo.api("api/status")["telemetry"] or {}
        keys = ("mode", "why_still", "q", "orientation_err", "image_err_px", "contact_state",
                "active_constraints", "k")  # fmt: skip
        raise AssertionError(f"mode never became {modes}; seen {seen}; now "
                             f"{ {k: t.get(k) for k in keys} }")  # fmt: skip

    def screenshot(self, name: str) -> Path:
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        path = SCREENSHOTS / f"{name}.png"
        self.page.screenshot(path=str(path))
        return path


@pytest.fixture(params=list(VIEWPORTS))
def viewport(request: pytest.FixtureRequest) -> tuple[int, int]:
    return VIEWPORTS[request.param]


@pytest.fixture
def console(browser: Any, demo: Demo) -> Iterator[ConsolePage]:
    """The console at 1280x800 (a test that wants another size uses ``console_at``)."""
    yield from _console(browser, demo, VIEWPORTS["1280x800"])


@pytest.fixture
def console_at(browser: Any, demo: Demo, viewport: tuple[int, int]) -> Iterator[ConsolePage]:
    """The console at each of VIEWPORTS."""
    yield from _console(browser, demo, viewport)


def _console(browser: Any, demo: Demo, size: tuple[int, int]) -> Iterator[ConsolePage]:
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    page = ConsolePage(context.new_page(), demo)
    try:
        yield page
        # A page closed mid-check leaves its check running at the service, and the next test's
        # first check of the same token met a 429 (one check per user at a time).
        with contextlib.suppress(Exception):
            page.page.wait_for_function(
                "() => !(window.octscan && window.octscan.flow().checkInFlight)", timeout=30000
            )
        errors = [e for e in page.errors if not any(x in e for x in page.expected)]
        assert errors == [], f"console errors: {errors}"
    finally:
        context.close()
