"""Scan recordings: what the bridge sent comes back byte for byte, and a killed writer loses at
most the last second while the file stays readable (octscan.controller.recording).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from octscan.bridge import cdr, messages
from octscan.bridge._msgdefs import MSG_DEFINITIONS
from octscan.bridge.jsonview import to_json
from octscan.controller import recording
from octscan.controller.recording import (
    RecordedMessage,
    RecordingError,
    ScanRecorder,
    read_recording,
    recording_summary,
    ros2msg_schema,
)

JOINTS = "octscan/v1/lab/state/joints"
FRAMES = "octscan/v1/lab/camera/frame"
BSCANS = "octscan/v1/lab/oct/bscan"
ESTIMATE = "/octscan/estimate"
T0_NS = 1_700_000_000_000_000_000


def _joint_state(rng: np.random.Generator, seq: int) -> messages.JointState:
    return messages.JointState(
        header=messages.Envelope(seq=seq, stamp_ns=T0_NS + seq * 10_000_000),
        position=rng.normal(size=5),
        velocity=rng.normal(size=5),
        target=rng.normal(size=5),
        last_command_seq=seq - 1,
        motion=messages.JointState.MOTION_FOLLOWING,
    )


def _frame(rng: np.random.Generator, seq: int) -> messages.EndoscopeFrame:
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    ok, jpeg = cv2.imencode(".jpg", image)
    assert ok
    return messages.EndoscopeFrame(
        header=messages.Envelope(seq=seq, stamp_ns=T0_NS + seq * 33_000_000),
        encoding="jpeg",
        width_px=64,
        height_px=48,
        fx_px=50.0,
        fy_px=51.0,
        cx_px=32.0,
        cy_px=24.0,
        distortion=rng.normal(size=5) * 0.01,
        data=jpeg.tobytes(),
    )


def _bscan(rng: np.random.Generator, seq: int) -> messages.BScan:
    return messages.BScan(
        header=messages.Envelope(seq=seq, stamp_ns=T0_NS + seq * 20_000_000),
        encoding="mono8",
        a_lines=64,
        depth_samples=32,
        start_radius_mm=0.45,
        depth_pixel_mm=0.0049,
        data=rng.integers(0, 256, 64 * 32, dtype=np.uint8).tobytes(),
    )


def _record_scan(path: Path, seed: int, n: int, **kwargs: Any) -> list[tuple[Any, ...]]:
    """Writes an interleaved scan and returns what was put, in order."""
    rng = np.random.default_rng(seed)
    put: list[tuple[Any, ...]] = []
    with ScanRecorder(path, metadata={"scan_id": f"seed{seed}"}, **kwargs) as rec:
        for k in range(n):
            t_ns = T0_NS + k * 5_000_000
            kind = k % 4
            if kind == 3:
                data = {"k": k, "depth_mm": float(rng.normal()), "uv_px": [1.5, k / 3], "ok": True}
                assert rec.put_json(ESTIMATE, data, t_ns)
                put.append((ESTIMATE, t_ns, t_ns, 0, "json", data))
                continue
            topic, msg = [
                (JOINTS, _joint_state(rng, k)),
                (FRAMES, _frame(rng, k)),
                (BSCANS, _bscan(rng, k)),
            ][kind]
            payload = cdr.encode(msg)
            publish_ns = t_ns - 1_000 * k
            assert rec.put_bridge(topic, msg.MSG, payload, t_ns, publish_ns, sequence=k)
            put.append((topic, t_ns, publish_ns, k, "cdr", payload))
    return put


def _as_put(m: RecordedMessage) -> tuple[Any, ...]:
    body = m.json() if m.encoding == "json" else m.data
    return (m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.encoding, body)


# ----- round trip -----


def test_a_recording_returns_every_message_identical_and_in_order(tmp_path: Path) -> None:
    path = tmp_path / "scan.mcap"
    put = _record_scan(path, seed=1, n=80)
    got = list(read_recording(path))
    assert [_as_put(m) for m in got] == put
    schema_of = {JOINTS: "JointState", FRAMES: "EndoscopeFrame", BSCANS: "BScan"}
    for m in got:
        if m.encoding == "cdr":
            assert m.schema_name == f"octscan_msgs/msg/{schema_of[m.topic]}"
            # The stored bytes are the bridge's: they decode to the message that was sent.
            decoded = cdr.decode(messages.MESSAGE_TYPES[schema_of[m.topic]], m.data)
            assert to_json(decoded) == to_json(m.bridge_message())
            assert decoded.header.seq == m.sequence
    frames = [m.bridge_message() for m in got if m.topic == FRAMES]
    assert isinstance(frames[0], messages.EndoscopeFrame)
    assert cv2.imdecode(np.frombuffer(frames[0].data, np.uint8), cv2.IMREAD_COLOR).shape == (
        48,
        64,
        3,
    )


def test_the_summary_counts_topics_and_times_from_the_footer_or_the_records(
    tmp_path: Path,
) -> None:
    path = tmp_path / "scan.mcap"
    put = _record_scan(path, seed=2, n=40)
    summary = recording_summary(path)
    assert summary["closed_cleanly"] and summary["end"] == "closed"
    assert summary["message_count"] == 40
    assert {t: s["count"] for t, s in summary["topics"].items()} == {
        JOINTS: 10,
        FRAMES: 10,
        BSCANS: 10,
        ESTIMATE: 10,
    }
    assert summary["topics"][BSCANS]["schema_name"] == "octscan_msgs/msg/BScan"
    assert summary["topics"][ESTIMATE]["encoding"] == "json"
    assert summary["start_time_ns"] == put[0][1] and summary["end_time_ns"] == put[-1][1]
    assert summary["metadata"] == {recording.METADATA_NAME: {"scan_id": "seed2"}}
    # The fast path (summary section) and the scan of the records agree.
    assert recording._summary_from_walk(path) == summary
    json.dumps(summary)


def test_a_closed_recording_is_indexed_for_foxglove_and_the_mcap_library(tmp_path: Path) -> None:
    path = tmp_path / "scan.mcap"
    put = _record_scan(path, seed=3, n=60, chunk_size_bytes=4096)
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) > 3
        theirs = [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in reader.iter_messages(log_time_order=False)
        ]
    ours = [(m.topic, m.log_time_ns, m.data) for m in read_recording(path)]
    assert theirs == ours and len(ours) == len(put)


# ----- schemas -----


def test_each_recorded_schema_is_ros2msg_that_an_independent_decoder_reads(
    tmp_path: Path,
) -> None:
    path = tmp_path / "all_types.mcap"
    sent = {}
    with ScanRecorder(path) as rec:
        for k, (name, cls) in enumerate(sorted(messages.MESSAGE_TYPES.items())):
            msg = cls() if name == "Envelope" else cls(header=messages.Envelope(seq=k + 7))
            sent[name] = msg
            assert rec.put_bridge(f"/bridge/{name}", name, cdr.encode(msg), T0_NS + k)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    recorded = {m.topic.removeprefix("/bridge/"): m for m in read_recording(path)}
    assert sorted(recorded) == sorted(messages.MESSAGE_TYPES)
    store = get_typestore(Stores.EMPTY)
    for schema in summary.schemas.values():
        type_name = schema.name.removeprefix("octscan_msgs/msg/")
        assert schema.encoding == "ros2msg"
        text = schema.data.decode()
        assert text == ros2msg_schema(type_name)
        # Only what the recording holds: the concatenated .msg text parses back into the same
        # fields, nested Envelope included, and decodes the recorded bytes.
        types = get_types_from_msg(text, schema.name)
        fields = [name for name, _ in types[schema.name][1]]
        assert fields == [f.name for f in cdr.schema(type_name).fields]
        if type_name != "Envelope":
            assert "octscan_msgs/msg/Envelope" in types
        store.register(types)
        theirs = store.deserialize_cdr(recorded[type_name].data, schema.name)
        if type_name != "Envelope":
            assert theirs.header.seq == sent[type_name].header.seq
            assert theirs.header.protocol_version == messages.PROTOCOL_VERSION


def test_the_ros2msg_text_follows_the_rosbag2_concatenation() -> None:
    text = ros2msg_schema("BScan")
    separator = "\n" + "=" * 80 + "\nMSG: octscan_msgs/Envelope\n"
    assert text == MSG_DEFINITIONS["BScan"] + separator + MSG_DEFINITIONS["Envelope"]
    assert ros2msg_schema("Envelope") == MSG_DEFINITIONS["Envelope"]
    with pytest.raises(ValueError, match="not a protocol message"):
        ros2msg_schema("Image")


# ----- crash safety -----

CHILD = """
import sys, time
from pathlib import Path
from octscan.bridge import cdr, messages
from octscan.controller.recording import ScanRecorder

rec = ScanRecorder(Path(sys.argv[1]), flush_period_s=1.0)
print("ready", flush=True)
t0 = time.monotonic()
i = 0
while True:
    now = time.time_ns()
    ok = rec.put_json("/test/counter", {"i": i, "wall_ns": now}, now)
    if i % 10 == 0:
        js = messages.JointState(header=messages.Envelope(seq=i // 10, stamp_ns=now))
        ok &= rec.put_bridge("/test/joints", "JointState", cdr.encode(js), now, sequence=i // 10)
    if not ok:
        sys.exit("queue full")
    i += 1
    time.sleep(max(0.0, t0 + i / 200 - time.monotonic()))
"""

KILL_AFTER_S = 2.5
LOSS_BOUND_S = 1.0
MACHINE_MARGIN_S = 0.5


def test_a_killed_writer_loses_at_most_the_last_second_and_the_file_reads(
    tmp_path: Path,
) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(KILL_AFTER_S)
        assert proc.poll() is None, "the writer stopped by itself"
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    got = list(read_recording(path))
    counters = [m.json() for m in got if m.topic == "/test/counter"]
    # A contiguous prefix: nothing missing before the last message read.
    assert [c["i"] for c in counters] == list(range(len(counters)))
    joints = [m for m in got if m.topic == "/test/joints"]
    assert [m.sequence for m in joints] == list(range(len(joints)))
    assert [cdr.decode(messages.JointState, m.data).header.seq for m in joints] == list(
        range(len(joints))
    )
    expected_order = []
    for c in counters:
        expected_order.append(("/test/counter", c["i"]))
        if c["i"] % 10 == 0:
            expected_order.append(("/test/joints", c["i"] // 10))
    order = [(m.topic, m.json()["i"] if m.topic == "/test/counter" else m.sequence) for m in got]
    assert order == expected_order[: len(order)]
    assert len(counters) >= 200, "not even the first sync reached the file"
    lost_s = (kill_ns - counters[-1]["wall_ns"]) * 1e-9
    print(f"killed after {KILL_AFTER_S} s: {len(counters)} counters kept, lost {lost_s:.3f} s")
    assert lost_s <= LOSS_BOUND_S + MACHINE_MARGIN_S
    summary = recording_summary(path)
    assert not summary["closed_cleanly"] and summary["end"] == "truncated"
    assert summary["message_count"] == len(got)


def test_a_recording_in_progress_reads_up_to_its_last_sync(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    period_s = 0.1
    with ScanRecorder(path, flush_period_s=period_s) as rec:
        put_at: list[float] = []
        start = time.monotonic()
        while time.monotonic() - start < 0.8:
            rec.put_json("/c", {"i": len(put_at)}, time.time_ns())
            put_at.append(time.monotonic())
            time.sleep(0.002)
        read_at = time.monotonic()
        live = [m.json()["i"] for m in read_recording(path)]
        assert live == list(range(len(live)))
        older = sum(t < read_at - period_s - 0.3 for t in put_at)
        assert len(live) >= older > 0
        assert rec.stats.syncs >= 3
        assert not recording_summary(path)["closed_cleanly"]
    assert [m.json()["i"] for m in read_recording(path)] == list(range(len(put_at)))


@pytest.fixture(scope="module")
def unfinished_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[Any]]:
    """A recording of small chunks whose writer never closed it, and its messages."""
    path = tmp_path_factory.mktemp("rec") / "unfinished.mcap"
    rng = np.random.default_rng(11)
    rec = ScanRecorder(path, flush_period_s=0.01, chunk_size_bytes=4096)
    for k in range(300):
        if k % 3:
            rec.put_json(ESTIMATE, {"k": k, "pad": "x" * int(rng.integers(0, 400))}, T0_NS + k)
        else:
            frame = messages.EndoscopeFrame(
                header=messages.Envelope(seq=k),
                data=rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8).tobytes(),
            )
            rec.put_bridge(FRAMES, "EndoscopeFrame", cdr.encode(frame), T0_NS + k, sequence=k)
        if k % 50 == 0:
            time.sleep(0.02)
    # Like a killed writer: everything synced, no summary, no footer.
    deadline = time.monotonic() + 5
    while rec.stats.messages_synced < 300 and time.monotonic() < deadline:
        time.sleep(0.01)
    data = path.read_bytes()
    rec.close()
    messages_ = list(read_recording(path))
    assert len(messages_) == 300
    return data, messages_


def _read_bytes(tmp_path: Path, name: str, data: bytes) -> list[RecordedMessage]:
    path = tmp_path / name
    path.write_bytes(data)
    return list(read_recording(path))


def test_any_truncation_reads_back_exactly_a_prefix(
    tmp_path: Path, unfinished_recording: tuple[bytes, list[RecordedMessage]]
) -> None:
    data, full = unfinished_recording
    rng = np.random.default_rng(5)
    offsets = sorted({0, 3, 8, 9, 12, len(data) - 1, *rng.integers(0, len(data), 50).tolist()})
    kept = []
    for offset in offsets:
        got = _read_bytes(tmp_path, f"cut{offset}.mcap", data[:offset])
        assert got == full[: len(got)], f"cut at {offset}"
        assert recording_summary(tmp_path / f"cut{offset}.mcap")["end"] == "truncated"
        kept.append(len(got))
    assert kept == sorted(kept), "a longer file never reads fewer messages"
    assert len(set(kept)) > 20, "the cuts should land in many different chunks"
    assert kept[0] == 0 and any(0 < k < len(full) // 10 for k in kept)
    assert _read_bytes(tmp_path, "whole.mcap", data) == full


def test_a_cleanly_closed_file_cut_anywhere_in_its_summary_keeps_every_message(
    tmp_path: Path,
) -> None:
    path = tmp_path / "closed.mcap"
    put = _record_scan(path, seed=4, n=30)
    data = path.read_bytes()
    data_end = data.rfind(bytes([0x0F]) + (4).to_bytes(8, "little"))  # the DataEnd record
    assert data_end > 0
    rng = np.random.default_rng(6)
    for offset in rng.integers(data_end + 13, len(data), 10).tolist():
        got = _read_bytes(tmp_path, f"cut{offset}.mcap", data[:offset])
        assert [_as_put(m) for m in got] == put
        summary = recording_summary(tmp_path / f"cut{offset}.mcap")
        assert not summary["closed_cleanly"] and summary["message_count"] == 30


def test_zero_filled_pages_after_a_power_loss_are_detected_not_decoded(
    tmp_path: Path, unfinished_recording: tuple[bytes, list[RecordedMessage]]
) -> None:
    data, full = unfinished_recording
    rng = np.random.default_rng(8)
    page = 4096
    damaged_somewhere = 0
    for start in sorted(rng.integers(0, len(data) // page, 30).tolist()):
        corrupt = bytearray(data + bytes(page))  # a zero tail, as ext4 may leave one
        corrupt[start * page : (start + 1) * page] = bytes(page)  # and a page never written
        got = _read_bytes(tmp_path, f"zero{start}.mcap", bytes(corrupt))
        assert got == full[: len(got)], f"zeroed page {start}"
        damaged_somewhere += len(got) < len(full)
        summary = recording_summary(tmp_path / f"zero{start}.mcap")
        assert summary["end"] in ("damaged", "truncated") and summary["problem"]
    assert damaged_somewhere > 20


def test_reading_a_file_that_is_no_mcap_is_an_error_but_an_empty_one_is_empty(
    tmp_path: Path,
) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert list(read_recording(tmp_path / "empty.mcap")) == []
    assert recording_summary(tmp_path / "empty.mcap")["message_count"] == 0
    (tmp_path / "text.mcap").write_text("not a recording")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(read_recording(tmp_path / "text.mcap"))


# ----- backpressure and bad input -----


@pytest.fixture
def stalled_disk(monkeypatch: pytest.MonkeyPatch) -> tuple[threading.Event, threading.Event]:
    """fsync on the recorder's thread waits until released: a disk that stalls."""
    entered, release = threading.Event(), threading.Event()
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        if threading.current_thread().name == "octscan-recorder":
            entered.set()
            release.wait(10)
        real_fsync(fd)

    monkeypatch.setattr(recording.os, "fsync", fsync)
    return entered, release


def test_a_stalled_writer_makes_put_refuse_without_blocking_and_count(
    tmp_path: Path, stalled_disk: tuple[threading.Event, threading.Event]
) -> None:
    entered, release = stalled_disk
    path = tmp_path / "stalled.mcap"
    rec = ScanRecorder(path, flush_period_s=0.01, queue_size=4)
    assert rec.put_json("/c", {"i": 0}, 1)
    assert entered.wait(5), "the writer never synced"
    results, durations_s = [], []
    for i in range(1, 21):
        start = time.perf_counter()
        results.append(rec.put_json("/c", {"i": i}, 1 + i))
        durations_s.append(time.perf_counter() - start)
    assert results == [True] * 4 + [False] * 16
    assert max(durations_s) < 0.05, "put() waited for the writer"
    stats = rec.stats
    assert (stats.messages_accepted, stats.messages_dropped) == (5, 16)
    release.set()
    rec.close()
    assert [m.json()["i"] for m in read_recording(path)] == [0, 1, 2, 3, 4]
    assert recording_summary(path)["closed_cleanly"]
    assert rec.stats.messages_synced == 5


def test_bad_input_raises_in_the_caller_and_the_writer_keeps_going(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    good = cdr.encode(messages.JointState())
    with ScanRecorder(path) as rec:
        with pytest.raises(TypeError, match="cdr_payload must be bytes"):
            rec.put_bridge(JOINTS, "JointState", "not bytes", 1)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="topic"):
            rec.put_bridge("", "JointState", good, 1)
        with pytest.raises(ValueError, match="not a protocol message"):
            rec.put_bridge(JOINTS, "sensor_msgs/Image", good, 1)
        with pytest.raises(ValueError, match="encapsulation"):
            rec.put_bridge(JOINTS, "JointState", b"\x00\x00\x00\x00" + good[4:], 1)
        with pytest.raises(ValueError, match="uint64"):
            rec.put_bridge(JOINTS, "JointState", good, -5)
        with pytest.raises(TypeError, match="not JSON-serialisable"):
            rec.put_json(ESTIMATE, {"when": object()}, 1)
        with pytest.raises(ValueError, match="not JSON-serialisable"):
            rec.put_json(ESTIMATE, {"depth_mm": float("nan")}, 1)
        with pytest.raises(TypeError, match="mapping"):
            rec.put_json(ESTIMATE, [1, 2], 1)  # type: ignore[arg-type]
        assert rec.put_bridge(JOINTS, "JointState", bytearray(good), 2)
        with pytest.raises(ValueError, match="carries octscan_msgs/msg/JointState"):
            rec.put_json(JOINTS, {"a": 1}, 3)
        assert rec.put_json(ESTIMATE, {"a": 1}, 4)
    assert rec.error is None
    assert [(m.topic, m.log_time_ns, m.data) for m in read_recording(path)] == [
        (JOINTS, 2, good),
        (ESTIMATE, 4, b'{"a":1}'),
    ]
    with pytest.raises(RecordingError, match="closed"):
        rec.put_json(ESTIMATE, {"a": 2}, 5)


def test_a_failing_disk_is_reported_to_put_and_close_not_swallowed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        if threading.current_thread().name == "octscan-recorder":
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(recording.os, "fsync", fsync)
    path = tmp_path / "full.mcap"
    rec = ScanRecorder(path, flush_period_s=0.01)
    rec.put_json("/c", {"i": 0}, 1)
    deadline = time.monotonic() + 5
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(RecordingError, match="No space left"):
        rec.put_json("/c", {"i": 1}, 2)
    with pytest.raises(RecordingError, match="writer failed"):
        rec.close()
    assert recording_summary(path)["closed_cleanly"] is False


def test_an_existing_recording_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "scan.mcap"
    _record_scan(path, seed=9, n=4)
    before = path.read_bytes()
    with pytest.raises(RecordingError, match="never overwritten"):
        ScanRecorder(path)
    assert path.read_bytes() == before
    assert len(list(read_recording(path))) == 4
