"""What an ended scan leaves behind, written after its end is said, never on the control loop.

When a scan ends the control loop takes from it what its files need (:class:`ScanOutput`),
publishes the final state at once and hands the output to :class:`OutputWriter`. The writer's
files thread closes the recording, writes ``metrics.json``, ``timeline.csv`` and ``scan.json``
and lets the scan's working data go; its reports thread then has the report (matplotlib, PNGs:
seconds of CPU) rendered by a worker process within a time budget. The files never wait for a
report: on a machine too busy for the reports to keep up with the scans (the worker runs at an
ordinary priority, below the real-time controller), the reports fall behind, not the files nor
the memory; past ``REPORT_BACKLOG`` waiting, the oldest waiting report is skipped. Meanwhile the
scan's summary says ``report: "pending"``; then ``"written"``, ``"failed"``, ``"skipped"`` or
``"none"`` (a scan with no step has no report). The metrics are computed before the end is
said (a few ms), so a client that sees the final state can read them at once.
"""

from __future__ import annotations

import csv
import json
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from octscan.workers import WORKER_NICE, Job, WorkerError, WorkerProcess

REPORT_PENDING = "pending"
REPORT_WRITTEN = "written"
REPORT_FAILED = "failed"
REPORT_NONE = "none"
REPORT_SKIPPED = "skipped"

REPORT_BACKLOG = 4
"""Reports waiting for the worker beyond this many: the oldest waiting one is skipped.

Measured: in a soak of back-to-back circle scans (7 s each) with ten viewers and the console
open, the report worker (seconds of CPU per report) fell behind the scans; when each scan's
files waited for its report, the controller's memory grew by about 170 MB a minute and the
recordings stayed open (bench_soak, 2026-12-21). A waiting report holds its inputs only (the
first frame, the timeline, the B-scans' numbers: under a MB); its B-scans stay in the recording
until the worker reads them."""


@dataclass
class ReportInputs:
    """Everything the report of one scan is drawn from (picklable: it goes to a worker)."""

    title: str
    first_frame: Any
    """The scan's first EndoscopeFrame message (the report's background)."""
    drawn_px: Any
    axis_c0_mm: Any
    visibility_rect_px: Any
    timeline: dict[str, list[Any]]
    tracked: list[tuple[int, dict[str, Any]]]
    """(B-scan seq, timeline row) of every tracking step: the seq of the B-scan the step used,
    read back from ``recording`` by the worker. A scan's B-scans are tens of MB; held here, a
    few reports waiting for the worker made the controller's memory swing by hundreds of MB
    (bench_soak, 2026-12-21), and the copy to the worker doubled it."""
    thresholds: tuple[float, float]
    spacing_mm: float
    control_period_s: float
    metadata: dict[str, Any]
    recording: str | None = None
    """The scan's ``scan.mcap`` (closed before the report is rendered): its ``/oct/bscan``."""
    bscan_spacing_mm: float = 0.1
    """path.bscan_spacing_mm: the along-path image's column width."""
    tissue_normal: Any = None
    """m in F_c0: the B-scans' spacing is measured in its plane (None: in 3D)."""


@dataclass
class ScanOutput:
    """One ended scan's files to write."""

    scan_id: str
    directory: Path
    summary: dict[str, Any]
    metrics: dict[str, Any] | None
    timeline_columns: Sequence[str]
    timeline: dict[str, list[Any]] | None
    recorder: Any = None
    sensing: Any = None
    """The scan's sensing, closed here (a board worker's join is no work for the loop)."""
    report: ReportInputs | None = None
    files_ready: threading.Event = field(default_factory=threading.Event)
    """Set once the recording is closed and the small files are written."""


SEARCH_WINDOW_MM = 10.0
"""A B-scan's place on the path is sought within this arc length of the point it aimed at."""


def tracked_bscan(
    message: Any, row: dict[str, Any], axis_c0_mm: Any, control_period_s: float
) -> Any:
    """A tracking step's B-scan message and timeline row as a report's TrackedBScan."""
    from octscan.perception.estimator import decode_bscan
    from octscan.scan.bscan_spacing import arc_length_on_path
    from octscan.scan.report import TrackedBScan

    axis = np.asarray(axis_c0_mm, dtype=float)
    k = int(row["k"])
    lens = np.array([row["t_x_mm"], row["t_y_mm"], row["t_z_mm"]], dtype=float)
    # Where the B-scan was taken: the lens projected on the path, near the point k it aimed at.
    s_k = float(np.sum(np.linalg.norm(np.diff(axis[: k + 1], axis=0), axis=1)))
    s_mm = float(arc_length_on_path(lens[None, :], axis, np.array([s_k]), SEARCH_WINDOW_MM)[0])
    return TrackedBScan(
        polar=decode_bscan(message),
        start_radius_mm=message.start_radius_mm,
        depth_pixel_mm=message.depth_pixel_mm,
        k=k,
        s_mm=s_mm,
        q=np.array([row["alpha_rad"], row["beta_rad"], row["d_mm"], row["qx_mm"],
                    row["qy_mm"]], dtype=float),
        lens_c0_mm=lens,
        n=np.array([row["n_x"], row["n_y"], row["n_z"]], dtype=float),
        time_s=float(row["step"]) * control_period_s,
        contact_state=int(row["contact_state"]),
    )  # fmt: skip


def recorded_bscans(recording: str | None, seqs: set[int]) -> dict[int, Any]:
    """The B-scan messages numbered ``seqs`` in a recording, by seq (those it holds)."""
    from octscan.bridge import keys, messages
    from octscan.controller.recording import read_recording

    if recording is None or not seqs:
        return {}
    wanted = {seq % 2**32: seq for seq in seqs}  # MCAP keeps a message's sequence in 32 bits
    topic = f"/{keys.OCT_BSCAN}"
    out: dict[int, Any] = {}
    for message in read_recording(Path(recording)):
        if message.topic == topic and message.sequence in wanted:
            bscan = message.bridge_message()
            if isinstance(bscan, messages.BScan) and int(bscan.header.seq) in seqs:
                out[int(bscan.header.seq)] = bscan
    return out


def render_report(directory: str, inputs: ReportInputs) -> float:
    """Write ``directory/report`` from ``inputs``; seconds it took. Runs in a worker process."""
    from octscan.perception.estimator import decode_frame
    from octscan.scan.report import write_report

    t0 = time.perf_counter()
    axis = np.asarray(inputs.axis_c0_mm, dtype=float)
    recorded = recorded_bscans(inputs.recording, {seq for seq, _ in inputs.tracked})
    # A B-scan the recorder dropped (its queue full: an event said so) leaves a gap in the
    # along-path image, filled from its neighbours within max_gap_mm like any other.
    bscans = [tracked_bscan(recorded[seq], row, axis, inputs.control_period_s)
              for seq, row in inputs.tracked if seq in recorded]  # fmt: skip
    timeline = inputs.timeline
    orientation, image_px = inputs.thresholds
    ok = (
        (np.asarray(timeline["contact_state"]) == 3)
        & (np.asarray(timeline["orientation_err"], dtype=float) < orientation)
        & (np.asarray(timeline["image_err_px"], dtype=float) < image_px)
    )
    if "at_point" in timeline:  # a sub-point short of point k does not reach it
        ok &= np.asarray(timeline["at_point"], dtype=bool)
    covered = np.zeros(len(axis), dtype=bool)
    covered[np.asarray(timeline["k"], dtype=int)[ok]] = True
    length = float(np.sum(np.linalg.norm(np.diff(axis, axis=0), axis=1)))
    write_report(
        Path(directory) / "report",
        title=inputs.title,
        frame_bgr=decode_frame(inputs.first_frame),
        drawn_px=inputs.drawn_px,
        covered=covered,
        timeline=timeline,
        bscans=bscans,
        visibility_rect_px=inputs.visibility_rect_px,
        thresholds=inputs.thresholds,
        # A column per path.bscan_spacing_mm; a gap: no B-scan within that of its centre.
        spacing_mm=inputs.bscan_spacing_mm,
        max_gap_mm=2.0 * inputs.bscan_spacing_mm,
        s_range_mm=(0.0, length),
        tissue_normal=inputs.tissue_normal,
        metadata=inputs.metadata,
    )
    return time.perf_counter() - t0


class OutputWriter:
    """Writes ended scans' files on a thread of its own, their reports in a worker process."""

    def __init__(
        self,
        report_timeout_s: float,
        on_event: Callable[[str, str], None],
        on_freed: Callable[[], None] | None = None,
    ) -> None:
        """``on_event(kind, text)`` tells the event log; ``on_freed()`` runs after each scan."""
        self.report_timeout_s = report_timeout_s
        self._on_event = on_event
        self._on_freed = on_freed
        # Each report frees its figures and B-scans (tens of MB): handed back before the next.
        # Warmed with a figure drawn: it starts at the size it keeps (a worker restarted after a
        # report past its budget grew 44 -> 190 MB over its next reports: a swing in RSS).
        self.worker = WorkerProcess("octscan-report", warm_modules=("octscan.scan.report",),
                                    warm_job=Job("octscan.scan.report", "warm_figures", {}),
                                    nice=WORKER_NICE, release_memory=True)  # fmt: skip
        self.worker.start()
        self._queue: queue.Queue[tuple[ScanOutput, Callable[[str], None]] | None] = queue.Queue()
        self._reports: deque[tuple[str, Path, ReportInputs, Callable[[str], None]]] = deque()
        self._reports_changed = threading.Condition()
        self._files_done = False
        self.skipped = 0
        """Reports skipped so far (the worker fell more than REPORT_BACKLOG behind)."""
        self._thread = threading.Thread(target=self._run, name="octscan-outputs", daemon=True)
        self._thread.start()
        self._report_thread = threading.Thread(target=self._run_reports, name="octscan-reports",
                                               daemon=True)  # fmt: skip
        self._report_thread.start()

    def submit(self, output: ScanOutput, done: Callable[[str], None]) -> None:
        """Write ``output``; ``done(report_state)`` once its report is written (or is not)."""
        self._queue.put((output, done))

    def _run(self) -> None:
        try:
            while (item := self._queue.get()) is not None:
                output, done = item
                report: ReportInputs | None = None
                try:
                    self._write(output)
                    report = output.report
                except Exception as exc:  # the scan's other files are what matters: say it
                    self._on_event("error", f"scan {output.scan_id}: writing its outputs "
                                            f"failed: {exc!r}")  # fmt: skip
                    done(REPORT_FAILED)
                else:
                    if report is None:
                        done(REPORT_NONE)
                    else:
                        self._queue_report(output.scan_id, output.directory, report, done)
                finally:
                    output.files_ready.set()
                    del output, item, report
                    if self._on_freed is not None:
                        self._on_freed()
        finally:
            with self._reports_changed:
                self._files_done = True
                self._reports_changed.notify_all()

    def _queue_report(
        self, scan_id: str, directory: Path, report: ReportInputs, done: Callable[[str], None]
    ) -> None:
        skipped = []
        with self._reports_changed:
            self._reports.append((scan_id, directory, report, done))
            while len(self._reports) > REPORT_BACKLOG:
                skipped.append(self._reports.popleft())
            self._reports_changed.notify_all()
        for old_id, _, _, old_done in skipped:
            self.skipped += 1
            old_done(REPORT_SKIPPED)
            self._on_event("report", f"scan {old_id}: report skipped: the report worker is "
                                     f"over {REPORT_BACKLOG} scans behind")  # fmt: skip

    def _run_reports(self) -> None:
        while True:
            with self._reports_changed:
                while not self._reports and not self._files_done:
                    self._reports_changed.wait()
                if not self._reports:
                    return  # the files thread has stopped and nothing is waiting
                scan_id, directory, report, done = self._reports.popleft()
            state = REPORT_FAILED
            try:
                state = self._render(scan_id, directory, report)
            finally:
                done(state)
                del report

    def _write(self, output: ScanOutput) -> None:
        try:
            if output.recorder is not None:
                output.recorder.close()
        finally:
            if output.sensing is not None:
                output.sensing.close()
        directory = output.directory
        if output.timeline is not None:
            with (directory / "timeline.csv").open("w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(output.timeline_columns)
                columns = (output.timeline[c] for c in output.timeline_columns)
                for values in zip(*columns, strict=True):
                    writer.writerow(values)
        (directory / "metrics.json").write_text(json.dumps(output.metrics or {}, indent=2))
        (directory / "scan.json").write_text(json.dumps(output.summary, indent=2))
        output.files_ready.set()

    def _render(self, scan_id: str, directory: Path, report: ReportInputs) -> str:
        try:
            took_s = self.worker.run(
                Job(__name__, "render_report", {"directory": str(directory), "inputs": report}),
                self.report_timeout_s,
            )  # fmt: skip
        except WorkerError as exc:
            self._on_event("error", f"scan {scan_id}: its report failed: {exc}")
            return REPORT_FAILED
        except Exception as exc:  # the reports thread outlives any one report
            self._on_event("error", f"scan {scan_id}: its report failed: {exc!r}")
            return REPORT_FAILED
        self._on_event("report", f"scan {scan_id}: report written ({took_s:.1f} s)")
        return REPORT_WRITTEN

    def close(self, timeout_s: float = 60.0) -> None:
        """Write what is queued (within ``timeout_s``), then stop the threads and the worker."""
        deadline = time.monotonic() + timeout_s
        self._queue.put(None)
        self._thread.join(timeout=timeout_s)
        self._report_thread.join(timeout=max(0.0, deadline - time.monotonic()))
        self.worker.close()
