"""The console's layout at 1280x800 and 1920x1080, checked from the DOM (issue 17).

Nothing truncated: the top bar (with the Acknowledge and Reset buttons shown, its longest state)
and the engineer's tables have ``scrollWidth <= clientWidth`` in every element; the tracking
plots are in the viewport during a scan; every plot has ticks on its y axis; the along-path image
is one canvas with both axes during and after the scan; the event log folds repeats and filters
by kind.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from console_scans import FINAL, end_scan, settle

if TYPE_CHECKING:
    from tests.console.conftest import ConsolePage

PAGE_WAIT_MS = 30000
"""A bound on a condition (as test_console.py's), not a latency."""
SIZES = ((1280, 800), (1920, 1080))
"""The issue's two sizes (conftest.VIEWPORTS'), both checked on one scan."""
PLOTS = ("plot-orientation", "plot-image", "plot-depth", "plot-3d", "plot-contact", "plot-rates")

OVERFLOWING = """(root) => {
  // Every element under root that cuts its content (text-overflow, overflow hidden or a scroll
  // bar): its scrollWidth exceeds its clientWidth. 1 px of rounding allowed.
  const out = [];
  for (const el of [root, ...root.querySelectorAll('*')]) {
    if (el.clientWidth === 0 || el.tagName === 'CANVAS' || el.closest('svg')) continue;
    if (el.scrollWidth > el.clientWidth + 1) {
      out.push(`${el.tagName.toLowerCase()}#${el.id}.${el.className}: `
               + `${el.scrollWidth} > ${el.clientWidth} (${(el.textContent || '').slice(0, 40)})`);
    }
  }
  return out;
}"""


def top_bar_overflow(page: Any) -> list[str]:
    """The top bar at its fullest: Acknowledge (the longest code) and Reset E-stop shown, the
    progress text of an ended scan. Set and measured in one task, before the page renders the
    next telemetry message (which hides them again)."""
    return list(
        page.evaluate(
            """() => {
      const find = """
            + OVERFLOWING
            + """;
      const ack = document.querySelector('#btn-ack');
      const reset = document.querySelector('#btn-estop-reset');
      const text = document.querySelector('#progress-text');
      const saved = [ack.hidden, ack.textContent, reset.hidden, text.textContent];
      ack.hidden = false;
      ack.textContent = 'Acknowledge command_timeout';
      reset.hidden = false;
      text.textContent = 'last scan: aborted';
      const bar = document.querySelector('#topbar');
      const out = find(bar);
      const box = bar.getBoundingClientRect();
      if (box.right > window.innerWidth + 1) out.push(`#topbar ends at ${box.right}`);
      [ack.hidden, ack.textContent, reset.hidden, text.textContent] = saved;
      return out;
    }"""
        )
    )


def start_scan(console: ConsolePage) -> str:
    console.open()
    # The module's demo is shared: a scan before this one left the camera where it ended, and the
    # test's polyline (fixed pixels) may be out of reach from there.
    console.home()
    console.draw_polyline()
    assert console.wait_check() == "ok"
    console.start()
    console.wait_mode("tracking", timeout_s=60)
    return str(console.demo.api("api/status")["scan"]["id"])


def _resize(page: Any, width: int, height: int) -> None:
    """The viewport at ``width`` x ``height``, laid out and drawn again (two animation frames)."""
    page.set_viewport_size({"width": width, "height": height})
    page.evaluate("() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def _in_view_during_the_scan(console: ConsolePage, scan_id: str) -> None:
    page = console.page
    width, height = page.viewport_size["width"], page.viewport_size["height"]
    # The plots get samples; every one of them is within the viewport, beside the B-scans.
    page.wait_for_function(
        "() => [...document.querySelectorAll('.plot-cell .uplot')]"
        ".every((u) => Number(u.dataset.yTicks) >= 2)",
        timeout=PAGE_WAIT_MS,
    )
    assert page.evaluate("() => [window.scrollX, window.scrollY]") == [0, 0]
    for testid in PLOTS:
        box = page.locator(f"[data-testid='{testid}']").bounding_box()
        assert box is not None and box["width"] > 150, testid
        assert box["y"] >= 0 and box["y"] + box["height"] <= height + 1, (testid, box)
        assert box["x"] >= 0 and box["x"] + box["width"] <= width + 1, (testid, box)
    for sel in ("#endoscope", "#bscan-polar", "#bscan-cart", "#btn-estop"):
        box = page.locator(sel).bounding_box()
        assert box["y"] + box["height"] <= height + 1, (sel, box)
    # Ticks on every y axis (the charts say how many they drew).
    ticks = page.evaluate(
        "() => Object.fromEntries([...document.querySelectorAll('.plot-cell')]"
        ".map((c) => [c.dataset.testid, Number(c.querySelector('.uplot').dataset.yTicks)]))"
    )
    assert all(n >= 2 for n in ticks.values()) and set(ticks) == set(PLOTS), ticks
    # The along-path image: one canvas with its two axes while the scan runs.
    canvas = page.locator("[data-testid='along-path-canvas']")
    page.wait_for_function(
        f"() => document.querySelector(\"[data-testid='along-path-canvas']\")"
        f".dataset.scan === {scan_id!r}",
        timeout=PAGE_WAIT_MS,
    )
    assert int(canvas.get_attribute("data-x-ticks")) >= 2
    assert int(canvas.get_attribute("data-y-ticks")) >= 2
    assert page.locator("#along-path img").count() == 0
    assert top_bar_overflow(page) == []
    assert page.evaluate("() => document.documentElement.scrollWidth") <= width
    console.screenshot(f"layout-tracking-{width}x{height}")


def test_nothing_is_truncated_and_the_plots_are_in_view_during_a_scan(
    console: ConsolePage,
) -> None:
    """Both sizes on one scan: the page resized while it tracks, then after its end."""
    page = console.page
    sizes = SIZES
    try:
        scan_id = start_scan(console)
        for width, height in sizes:
            _resize(page, width, height)
            _in_view_during_the_scan(console, scan_id)
        # After the scan: the same canvas, with the final image (the report's, flattened).
        end_scan(console.demo)
        console.wait_mode(*FINAL, timeout_s=30)
        canvas = page.locator("[data-testid='along-path-canvas']")
        page.wait_for_function(
            f"() => document.querySelector(\"[data-testid='along-path-canvas']\")"
            f".dataset.final === {scan_id!r}",
            timeout=2 * PAGE_WAIT_MS,
        )
        for width, height in sizes:
            _resize(page, width, height)
            assert int(canvas.get_attribute("data-x-ticks")) >= 2
            assert int(canvas.get_attribute("data-y-ticks")) >= 2
            assert top_bar_overflow(page) == []
    finally:
        settle(console.demo)


def test_the_engineer_tables_fit_and_the_event_log_folds_and_filters(
    console_at: ConsolePage,
) -> None:
    console = console_at
    demo = console.demo
    # Five alike events: the lease taken five times by the same user.
    for _ in range(5):
        demo.post("api/lease", {"deadman": False})
    demo.post("api/lease", method="DELETE")
    console.open()
    page = console.page
    width = page.viewport_size["width"]
    page.click("#tab-engineer")
    page.wait_for_function(
        "() => document.querySelector(\"[data-testid='stream-table'] tr[data-stream='fault']\")"
        " && document.querySelector(\"[data-testid='event-log'] tr[data-kind='lease']\")",
        timeout=PAGE_WAIT_MS,
    )
    # The fault stream carries events: its age is not shown as a staleness.
    age = page.locator("[data-testid='stream-table'] tr[data-stream='fault'] td").nth(3)
    assert "bad" not in (age.get_attribute("class") or "")
    # One row for the repeats, its count shown.
    rows = page.locator("[data-testid='event-log'] tr[data-kind='lease']", has_text="taken by")
    texts = rows.all_inner_texts()
    taken = [t for t in texts if "(no dead-man)" in t]
    assert len(taken) == 1, texts
    row = rows.filter(has_text="(no dead-man)")
    assert int(row.get_attribute("data-count")) >= 5
    assert f"×{row.get_attribute('data-count')}" in taken[0]
    # The kind filter hides the lease rows and only them.
    box = page.locator("[data-testid='event-filter'] input[data-kind='lease']")
    box.uncheck()
    assert not row.is_visible()
    others = page.locator("[data-testid='event-log'] tbody tr:not([data-kind='lease'])")
    assert others.count() == 0 or others.first.is_visible()
    box.check()
    assert row.is_visible()
    # The tables fit: no cut column, no element wider than its box.
    for testid in ("stream-table", "event-log", "scan-list"):
        root = f"document.querySelector(\"[data-testid='{testid}']\").closest('.eng-box')"
        cut = page.evaluate(f"() => ({OVERFLOWING})({root})")
        assert cut == [], (testid, cut)
    assert top_bar_overflow(page) == []
    assert page.evaluate("() => document.documentElement.scrollWidth") <= width
    console.screenshot(f"layout-engineer-{width}x{page.viewport_size['height']}")
