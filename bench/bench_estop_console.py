"""Benchmark of the E-stop as the consoles show it: from the click to "engaged" on screen.

    .venv/bin/python bench/bench_estop_console.py [--trials 10] [--json out.json]

An ``octscan demo`` (real-time twin and service, no 3D view) runs the polyline, started through
the API; two consoles (Debian's chromium, headless, no GPU, 1280x800) watch it. 0.6 s into each
scan the first console's E-STOP is clicked (its handler, from the page), and each page times
itself:

- **shown**: the click to the DOM saying engaged (the button, the mode badge): the same task;
- **painted**: the click to the next animation frame after it (the browser paints it);
- **answered**: the click to ``POST /api/estop``'s answer (engaged at the service, the scan
  ended by the controller);
- **other console**: the click (wall clock) to the second console's first telemetry saying
  engaged (the bridge's status through the controller and the web process).

Target: shown and painted p99 <= 100 ms on the clicking console (the issue's figure); the other
console's is reported (telemetry-bound). Exit status 1 if missed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import _free_port, start_demo, stop_demo  # noqa: E402

TARGET_MS = 100.0
POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]

PRESS = """() => {
  const b = document.querySelector('#btn-estop');
  const mode = document.querySelector('#mode');
  window.benchShown = null;
  const t0 = performance.now();
  new MutationObserver((_, obs) => {
    if (mode.dataset.mode === 'fault' && b.dataset.engaged === 'true') {
      window.benchShown = performance.now() - t0;
      obs.disconnect();
    }
  }).observe(mode, {attributes: true, attributeFilter: ['data-mode']});
  b.click();
}"""


def _stats(values_ms: list[float]) -> dict[str, float]:
    if not values_ms:
        return {"n": 0}
    a = np.array(values_ms)

    def r(v: float) -> float:
        return round(float(v), 1)

    return {"median_ms": r(np.median(a)), "p99_ms": r(np.percentile(a, 99)), "max_ms": r(a.max()),
            "n": len(a)}  # fmt: skip


def bench(trials: int) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="octscan-bench-estop-console-"))
    port = _free_port()
    demo, api, log = start_demo(tmp, port, "--set", "service.viser_port=0")
    url = f"http://127.0.0.1:{port}"
    shown: list[float] = []
    painted: list[float] = []
    answered: list[float] = []
    other_ms: list[float] = []
    errors: list[str] = []
    try:
        api.take_control()
        chromium = os.environ.get("OCTSCAN_CHROMIUM", "/usr/bin/chromium")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
            pages = []
            for _ in range(2):
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.goto(f"{url}/#token={os.environ['OCTSCAN_TOKEN']}")
                page.wait_for_function("() => window.octscan && window.octscan.stats().frames > 3",
                                       timeout=60000)  # fmt: skip
                pages.append(page)
            a, b = pages
            for _ in range(trials):
                api.set_path(image_points=POLYLINE)
                scan_id = api.start()["id"]
                a.wait_for_function("() => ['positioning', 'tracking'].includes("
                                    "document.querySelector('#mode').dataset.mode)",
                                    timeout=30000)  # fmt: skip
                time.sleep(0.6)
                a.evaluate(PRESS)
                a.wait_for_function("() => window.__octscanEstop.answered_ms !== null"
                                    " && window.benchShown !== null"
                                    " && window.__octscanEstop.painted_ms !== null",
                                    timeout=30000)  # fmt: skip
                t = a.evaluate("() => window.__octscanEstop")
                shown.append(float(a.evaluate("() => window.benchShown")))
                painted.append(t["painted_ms"] - t["clicked_ms"])
                answered.append(t["answered_ms"] - t["clicked_ms"])
                b.wait_for_function("() => window.__octscanEstopSeen.telemetry_epoch_ms !== null"
                                    f" && window.__octscanEstopSeen.telemetry_epoch_ms >= "
                                    f"{t['clicked_epoch_ms']} - 50", timeout=30000)  # fmt: skip
                seen = b.evaluate("() => window.__octscanEstopSeen.telemetry_epoch_ms")
                other_ms.append(seen - t["clicked_epoch_ms"])
                api.wait(scan_id, timeout_s=20)
                api.estop_reset()
                for page in pages:
                    page.wait_for_function("() => document.body.dataset.estop === 'false'",
                                           timeout=30000)  # fmt: skip
            browser.close()
        return {"trials": trials, "shown": _stats(shown), "painted": _stats(painted),
                "answered": _stats(answered), "other_console": _stats(other_ms),
                "console_errors": errors}  # fmt: skip
    finally:
        api.close()
        stop_demo(demo)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    result = bench(args.trials)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    ok = result["shown"]["p99_ms"] <= TARGET_MS and result["painted"]["p99_ms"] <= TARGET_MS
    ok = ok and not result["console_errors"]
    print(f"target (shown and painted p99 <= {TARGET_MS} ms, no console error): "
          f"{'met' if ok else 'MISSED'}", file=sys.stderr)  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
