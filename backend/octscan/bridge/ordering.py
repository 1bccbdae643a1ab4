"""Which messages of an ordered stream (joint states, frames, B-scans) become the latest.

A measurement stream's messages carry a seq and a stamp (the envelope). Taking any message
whose seq is above the largest seen lets one forged message with ``seq = 2**62`` win for good:
every real message after it is "older", and the service keeps the forged pose while the robot
moves. :class:`Ordering` takes a message only when it lies in a **window** after the last one
taken: seq in ``(last, last + seq_window]`` and stamp in ``[last, last + stamp_window_ns]``.

A source that restarted its numbers, or jumped after a long pause, is followed again once
``resync_run`` consecutive messages agree with one another outside the window (a run): one
forged message makes a run of one, and the real stream, still inside the window, goes on being
taken. The source's own restart, seen on its liveliness token, starts the order over at once
(:meth:`reset`).
"""

from __future__ import annotations

from dataclasses import dataclass

SEQ_WINDOW = 1000
"""Messages a stream may skip between two taken ones (20 s of a 50 Hz stream)."""
STAMP_WINDOW_NS = 10_000_000_000
"""How far [ns] a message's stamp may be ahead of the last taken one's."""
RESYNC_RUN = 10
"""Consecutive messages outside the window, in order among themselves, that are followed."""


@dataclass
class _Run:
    seq: int
    stamp_ns: int
    count: int


class Ordering:
    """The order check of one stream: :meth:`offer` each message's seq and stamp."""

    def __init__(
        self,
        seq_window: int = SEQ_WINDOW,
        stamp_window_ns: int = STAMP_WINDOW_NS,
        resync_run: int = RESYNC_RUN,
    ) -> None:
        self.seq_window = seq_window
        self.stamp_window_ns = stamp_window_ns
        self.resync_run = resync_run
        self.last_seq = -1
        self.last_stamp_ns = 0
        self._run: _Run | None = None
        self.resyncs = 0
        """Times a run outside the window was followed (a source restarted without a word)."""

    def reset(self) -> None:
        """The source restarted: the next message is taken whatever its seq and stamp."""
        self.last_seq, self.last_stamp_ns, self._run = -1, 0, None

    def _follows(self, seq: int, stamp_ns: int, last_seq: int, last_stamp_ns: int) -> bool:
        return (last_seq < seq <= last_seq + self.seq_window
                and last_stamp_ns <= stamp_ns <= last_stamp_ns + self.stamp_window_ns)  # fmt: skip

    def offer(self, seq: int, stamp_ns: int) -> str | None:
        """None when the message is taken (the new last), else why it is refused."""
        if self.last_seq < 0 or self._follows(seq, stamp_ns, self.last_seq, self.last_stamp_ns):
            self._take(seq, stamp_ns)
            return None
        run = self._run
        if run is not None and self._follows(seq, stamp_ns, run.seq, run.stamp_ns):
            run.seq, run.stamp_ns, run.count = seq, stamp_ns, run.count + 1
        else:
            run = self._run = _Run(seq, stamp_ns, 1)
        if run.count >= self.resync_run:
            self.resyncs += 1
            self._take(seq, stamp_ns)
            return None
        if seq <= self.last_seq or stamp_ns < self.last_stamp_ns:
            return (f"out of order: seq {seq} stamp {stamp_ns} after seq {self.last_seq} "
                    f"stamp {self.last_stamp_ns}")  # fmt: skip
        return (f"outside the window: seq {seq} stamp {stamp_ns} more than {self.seq_window} "
                f"messages or {self.stamp_window_ns / 1e9:g} s after seq {self.last_seq} "
                f"stamp {self.last_stamp_ns}")  # fmt: skip

    def _take(self, seq: int, stamp_ns: int) -> None:
        self.last_seq, self.last_stamp_ns, self._run = seq, stamp_ns, None
