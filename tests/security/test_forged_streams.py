"""One forged measurement cannot blind the service, and a stream it no longer takes is a fault.

Before: a single ``JointState`` with ``seq = 2**62`` and a false pose became the latest joint
state for good (every real one after it "older", 494 refused in 5 s) and the next scan drove the
real robot from the false pose, with no fault and no event.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from octscan.bridge import cdr, keys
from octscan.bridge import messages as msg
from octscan.bridge.ordering import RESYNC_RUN, SEQ_WINDOW, Ordering
from twin_service import wait_final

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]
MS = 1_000_000


def _stream(order: Ordering, seqs: range, t0_ns: int = 0) -> list[str | None]:
    return [order.offer(s, t0_ns + s * 20 * MS) for s in seqs]


def test_a_forged_seq_far_ahead_is_refused_and_the_real_stream_goes_on():
    order = Ordering()
    assert _stream(order, range(1, 50)) == [None] * 49
    assert order.offer(2**62, 49 * 20 * MS) is not None  # the forged one
    assert order.offer(2**62, 2**62) is not None
    assert _stream(order, range(50, 100)) == [None] * 50  # still taken, every one
    assert order.last_seq == 99 and order.resyncs == 0


def test_replayed_duplicated_and_back_dated_messages_are_refused():
    order = Ordering()
    _stream(order, range(1, 11))
    assert order.offer(10, 10 * 20 * MS) is not None  # duplicate
    assert order.offer(5, 11 * 20 * MS) is not None  # replayed
    assert order.offer(11, 1) is not None  # back-dated
    assert order.offer(11, 11 * 20 * MS) is None


def test_a_source_that_restarts_its_numbers_is_followed_after_a_run():
    order = Ordering()
    _stream(order, range(1, 200))
    # It restarted from 0 (its liveliness token not seen): a run of RESYNC_RUN agreeing messages.
    later = 10**12
    answers = [order.offer(s, later + s * 20 * MS) for s in range(0, RESYNC_RUN)]
    assert all(a is not None for a in answers[:-1])  # refused, until...
    assert answers[-1] is None and order.last_seq == RESYNC_RUN - 1 and order.resyncs == 1
    # ... and a restart seen on its liveliness takes the next message at once.
    order.reset()
    assert order.offer(0, 5) is None


def test_forged_messages_scattered_far_ahead_never_make_a_run():
    order = Ordering()
    _stream(order, range(1, 20))
    rng = np.random.default_rng(0)
    for i in range(20, 400):
        if i % 3 == 0:  # a forger's scattered seqs far ahead, among the real ones
            assert order.offer(int(rng.integers(SEQ_WINDOW * 10, 2**62)), i * 20 * MS)
        assert order.offer(i, i * 20 * MS) is None
    assert order.resyncs == 0


@pytest.fixture
def own_service(tmp_path: Path, twin_service: Any) -> Iterator[tuple[Any, Any, Any]]:
    with twin_service(tmp_path / "scans") as triple:
        yield triple


def _forge_joint_state(runtime: Any, config: Any, seq: int, stamp_ns: int) -> None:
    """A false pose put on the controller's own session (its subscriber gets local puts)."""
    fake = msg.JointState(position=np.full(5, 7.0), velocity=np.zeros(5), target=np.zeros(5))
    fake.header = msg.Envelope(seq=seq, stamp_ns=stamp_ns)
    runtime.client.session.put(keys.key(config.bridge.robot_id, keys.STATE_JOINTS),
                               cdr.encode(fake))  # fmt: skip


def _final(client: Any, scan_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    return dict(wait_final(client, scan_id, timeout_s, files=False))


def test_one_forged_joint_state_mid_scan_changes_nothing(own_service):
    client, runtime, config = own_service
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    joints = runtime.client.joints
    deadline = time.monotonic() + 20
    while joints.latest() is None or client.get(f"/api/scans/{scan_id}").json()["steps"] < 10:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    refused = joints.stats().rejected_stale
    _forge_joint_state(runtime, config, 2**62, joints.latest().header.stamp_ns + 1)
    deadline = time.monotonic() + 5
    while joints.stats().rejected_stale == refused:
        assert time.monotonic() < deadline, "the forged joint state was never refused"
        time.sleep(0.01)
    time.sleep(0.3)
    latest = joints.latest()
    assert latest is not None and not np.any(latest.position == 7.0)
    assert joints.stats().rejected_stale == refused + 1  # the real ones all taken
    final = _final(client, scan_id)
    assert final["state"] == "done", final


def test_a_joint_state_stream_no_longer_taken_ends_the_scan_in_fault(own_service):
    client, runtime, config = own_service
    assert client.post("/api/path", json={"image_points": POLYLINE}).status_code == 200
    scan_id = client.post("/api/scan/start").json()["id"]
    deadline = time.monotonic() + 20
    while client.get(f"/api/scans/{scan_id}").json()["steps"] < 10:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    # The old poisoning, by hand: an order that refuses every real message from now on.
    order = runtime.client.joints._ordering
    order.resync_run = 10**9
    order.last_seq, order.last_stamp_ns = 2**62, 2**62
    t0 = time.monotonic()
    final = _final(client, scan_id, timeout_s=10.0)
    took_s = time.monotonic() - t0
    assert final["state"] == "fault" and "joint-state stream is stale" in final["reason"], final
    assert took_s < 5.0, took_s  # bridge_lost_after_s (0.25 s) and a step: loosely
