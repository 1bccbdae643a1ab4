"""An ended scan's files never wait for its report: reports fall behind a busy machine, files not.

The report worker runs at an ordinary priority below the real-time controller; scans that end
faster than their reports render must still have their recordings closed and their files
written at once, and the reports waiting beyond ``REPORT_BACKLOG`` are skipped, not kept. A
waiting report holds no B-scan: its worker reads them back from the scan's recording.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from octscan.bridge import cdr, keys, messages
from octscan.controller.recording import ScanRecorder
from octscan.controller.scan_outputs import (
    REPORT_BACKLOG,
    REPORT_SKIPPED,
    REPORT_WRITTEN,
    OutputWriter,
    ReportInputs,
    ScanOutput,
    recorded_bscans,
)


class _SlowWorker:
    """A report worker that renders nothing until released."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.jobs = 0

    def run(self, job: Any, timeout_s: float) -> float:
        self.jobs += 1
        self.started.set()
        self.release.wait(30.0)
        return 0.01

    def close(self) -> None:
        self.release.set()


def _output(directory: Path, i: int) -> ScanOutput:
    d = directory / f"scan-{i}"
    d.mkdir()
    report = ReportInputs(title=f"scan {i}", first_frame=None, drawn_px=[], axis_c0_mm=[],
                          visibility_rect_px=None, timeline={}, tracked=[], thresholds=(0.1, 5.0),
                          spacing_mm=1.0, control_period_s=0.02, metadata={})  # fmt: skip
    return ScanOutput(scan_id=f"scan-{i}", directory=d, summary={"id": i},
                      metrics={"steps": 1}, timeline_columns=("step",),
                      timeline={"step": [0, 1]}, report=report)  # fmt: skip


def test_files_are_written_while_reports_wait_and_the_oldest_waiting_reports_are_skipped(tmp_path):
    events: list[tuple[str, str]] = []
    writer = OutputWriter(60.0, lambda kind, text: events.append((kind, text)))
    real, slow = writer.worker, _SlowWorker()
    real.close()
    writer.worker = slow  # type: ignore[assignment]
    states: dict[int, str] = {}
    n = REPORT_BACKLOG + 3
    outputs = [_output(tmp_path, i) for i in range(n)]
    try:

        def submit(i: int) -> None:
            writer.submit(outputs[i], lambda state: states.__setitem__(i, state))

        submit(0)
        assert slow.started.wait(10.0)  # the first report renders (and hangs)
        for i in range(1, n):
            submit(i)
        # Every scan's files, although the first report is still rendering.
        for output in outputs:
            assert output.files_ready.wait(10.0), output.scan_id
            lines = (output.directory / "timeline.csv").read_text().splitlines()
            assert lines == ["step", "0", "1"], lines
        # One rendering, REPORT_BACKLOG waiting: the rest (the oldest waiting) skipped.
        skipped = [i for i, s in states.items() if s == REPORT_SKIPPED]
        assert len(skipped) == n - 1 - REPORT_BACKLOG, states
        assert all(i < n - REPORT_BACKLOG for i in skipped), states  # the newest are kept
        assert sum("report skipped" in text for _, text in events) == len(skipped), events
    finally:
        slow.release.set()
        writer.close(30.0)
    assert sorted(states) == list(range(n)), states
    assert [i for i, s in states.items() if s == REPORT_WRITTEN] == sorted(
        set(range(n)) - set(skipped)
    ), states


def _bscan(seq: int, value: int) -> messages.BScan:
    return messages.BScan(header=messages.Envelope(seq=seq, stamp_ns=1_000 + seq), encoding="mono8",
                          a_lines=8, depth_samples=4, start_radius_mm=0.45, depth_pixel_mm=0.005,
                          data=bytes([value]) * 32)  # fmt: skip


def test_the_report_reads_the_b_scans_its_steps_used_back_from_the_recording(tmp_path):
    """By their seq (past MCAP's 32 bits too), from the B-scan topic only; one not recorded is
    absent (a gap in the along-path image), not an error."""
    big = 2**32 + 7  # recorded as 7 by MCAP's 32-bit sequence
    sent = {3: _bscan(3, 30), 4: _bscan(4, 40), big: _bscan(big, 70), 7: _bscan(7, 77)}
    path = tmp_path / "scan.mcap"
    with ScanRecorder(path, metadata={"scan_id": "t"}) as rec:
        for seq, bscan in sent.items():
            assert rec.put_bridge(f"/{keys.OCT_BSCAN}", bscan.MSG, cdr.encode(bscan), 10 + seq,
                                  sequence=seq)  # fmt: skip
        state = messages.JointState(header=messages.Envelope(seq=4, stamp_ns=5),
                                    position=np.zeros(5), velocity=np.zeros(5),
                                    target=np.zeros(5), last_command_seq=0, motion=0)  # fmt: skip
        assert rec.put_bridge(f"/{keys.STATE_JOINTS}", state.MSG, cdr.encode(state), 20,
                              sequence=4)  # fmt: skip
    got = recorded_bscans(str(path), {4, big, 9})
    assert sorted(got) == [4, big]  # 9 was never recorded; 7 (= big mod 2**32) not asked for
    for seq in (4, big):
        assert (got[seq].header.seq, got[seq].data) == (seq, sent[seq].data)
    assert recorded_bscans(None, {4}) == {} and recorded_bscans(str(path), set()) == {}
