"""Crash-safe scan recordings in MCAP, the robotics log format Foxglove opens.

A recording holds every message of one scan with its time: the robot bridge's protocol messages
(endoscope frames, B-scans, joint states, commands...) exactly as the bridge sent them, CDR bytes
with their ``.msg`` text as ``ros2msg`` schema (shared/PROTOCOL.md §3), and the service's own
estimates, telemetry, path and events as JSON channels (``jsonschema`` + ``json``).

**The promise**: a killed service loses at most the last second of a recording, and the file stays
readable. :class:`ScanRecorder` writes on its own thread from a bounded queue (``put_*`` never
blocks the control loop; a full queue refuses and counts), and every ``flush_period_s`` it
*syncs*: everything put before the sync began is written to the file and ``os.fsync``-ed. The
file only ever grows by appending, so after a kill (SIGKILL, power loss) it is a valid MCAP
prefix up to the last sync, plus perhaps a torn record that :func:`read_recording` recognises
and stops at. The fsync is for the host going down with the service (power loss, kernel panic):
a SIGKILL alone keeps whatever reached the OS, which includes every chunk that filled up before
the kill, so with images flowing a killed service loses a fraction of a second.

**Chunked, one chunk closed at each sync** (chunks of at most ``chunk_size_bytes``, zstd), rather
than unchunked records:

- a cleanly closed file then carries chunk and message indexes, so Foxglove and the ``mcap`` CLI
  seek by time in a multi-gigabyte scan instead of reading it whole: an unchunked MCAP has no
  message index at all (Foxglove's advice: chunk indexes present, chunks of 4 MB or less);
- every chunk carries a CRC of its content, so a torn or zero-filled tail after a power loss is
  *detected*, not decoded as messages; unchunked Message records carry no checksum;
- the loss bound is the same (nothing after the last sync is promised either way); the cost is
  the open chunk held in memory and chunks a little smaller than they could be.

A clean :meth:`ScanRecorder.close` also writes the summary section (schemas, channels,
statistics, chunk indexes) and the footer; :func:`recording_summary` reads that when present and
falls back to a scan of the records when the writer was killed.

Needs an ``mcap`` whose ``Writer`` has ``flush()`` (close the open chunk on demand; 1.6 has it).
"""

from __future__ import annotations

import io
import json
import math
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypedDict

import lz4.frame
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import ReadDataStream
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

import octscan
from octscan.bridge import cdr, messages
from octscan.bridge._msgdefs import MSG_DEFINITIONS
from octscan.errors import OctscanError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS2MSG_PACKAGE = "octscan_msgs"
SCHEMA_PREFIX = f"{ROS2MSG_PACKAGE}/msg/"
"""Schema names of bridge messages: ``octscan_msgs/msg/<Type>``, as ROS 2 tools look them up."""
ROS2MSG_SEPARATOR = "=" * 80
"""The delimiter line before each dependency of a ``ros2msg`` schema (MCAP spec appendix)."""
JSON_SCHEMA = b'{"type": "object"}'
"""The minimal JSON Schema of the JSON channels: each message is one object."""
DEFAULT_JSON_SCHEMA_NAME = "octscan/json"
CHUNK_COMPRESSION = CompressionType.ZSTD
"""As Foxglove advises. JPEG frames do not shrink, raw mono8 B-scans do; on a scan's mix (30 Hz
frames, 50 Hz B-scans) the file is 16 % smaller and the writer still keeps up at ~35x real time."""
METADATA_NAME = "octscan.scan"
"""Name of the Metadata record that holds the recorder's ``metadata``."""

_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1

if not hasattr(Writer, "flush"):  # pragma: no cover - depends on the installed mcap
    raise ImportError("octscan recordings need mcap with Writer.flush() (mcap >= 1.6)")


class RecordingError(OctscanError):
    """A recording cannot be written or is not an MCAP file."""


def ros2msg_schema(type_name: str) -> str:
    """The ``ros2msg`` schema text of a protocol message, dependencies included.

    As rosbag2 writes it (and Foxglove reads it): the type's ``.msg`` text, then for each nested
    type, depth first and once each, a newline, a line of 80 ``=``, ``MSG: octscan_msgs/<Type>``
    and that type's ``.msg`` text.
    """
    if type_name not in MSG_DEFINITIONS:
        raise ValueError(
            f"{type_name!r} is not a protocol message; known: {sorted(MSG_DEFINITIONS)}"
        )
    seen: set[str] = set()

    def full_text(name: str) -> str:
        text = MSG_DEFINITIONS[name]
        dependencies = sorted(
            {f.base for f in cdr.schema(name).fields if f.base in MSG_DEFINITIONS}
        )
        for dep in dependencies:
            if dep not in seen:
                seen.add(dep)
                text += f"\n{ROS2MSG_SEPARATOR}\nMSG: {ROS2MSG_PACKAGE}/{dep}\n" + full_text(dep)
        return text

    return full_text(type_name)


@dataclass(frozen=True)
class RecorderStats:
    """What the recorder has done so far."""

    messages_accepted: int
    """put_* calls that returned True."""
    messages_dropped: int
    """put_* calls refused because the queue was full: the writer fell behind."""
    messages_written: int
    """Handed to the MCAP writer (in memory or in the file)."""
    messages_synced: int
    """In the file and fsynced at the last sync: what survives a kill now."""
    bytes_synced: int
    """File size at the last sync [bytes]."""
    syncs: int
    last_sync_monotonic_s: float | None
    """``time.monotonic()`` when the last sync finished (None before the first)."""
    max_sync_duration_s: float
    """Longest sync so far (closing the chunk, writing it, fsync) [s]."""


@dataclass(frozen=True)
class RecordedMessage:
    """One message read back from a recording."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    schema_name: str
    """``octscan_msgs/msg/<Type>`` for bridge messages, the JSON schema's name otherwise."""
    encoding: str
    """The channel's message encoding: ``"cdr"`` or ``"json"``."""
    data: bytes

    def json(self) -> Any:
        """The decoded JSON of a JSON message."""
        if self.encoding != MessageEncoding.JSON:
            raise ValueError(f"{self.topic}: a {self.encoding!r} message, not JSON")
        return json.loads(self.data)

    def bridge_message(self) -> messages.Message:
        """The protocol dataclass of a CDR message (raises cdr.ProtocolError if it is not one)."""
        cls = messages.MESSAGE_TYPES.get(self.schema_name.removeprefix(SCHEMA_PREFIX))
        if self.encoding != MessageEncoding.CDR or cls is None:
            raise ValueError(f"{self.topic}: {self.schema_name} is not a protocol message")
        decoded: messages.Message = cdr.decode(cls, self.data)
        return decoded


class TopicSummary(TypedDict):
    count: int
    schema_name: str
    encoding: str


class RecordingSummary(TypedDict):
    """What :func:`recording_summary` reports; JSON-ready."""

    closed_cleanly: bool
    """The footer and the final magic are there: close() ran to the end."""
    end: Literal["closed", "truncated", "damaged"]
    """How the records end: footer; an incomplete last record (a killed writer); or a record
    that is complete but inconsistent (bad CRC, zero-filled tail), where reading stopped."""
    problem: str | None
    """What stopped the reading, for "truncated" and "damaged"."""
    message_count: int
    start_time_ns: int | None
    """Smallest log time [ns]; None without messages."""
    end_time_ns: int | None
    topics: dict[str, TopicSummary]
    metadata: dict[str, dict[str, str]]


class _Entry(NamedTuple):
    topic: str
    schema_name: str
    encoding: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


_STOP = object()
"""Queued by close(): the writer finishes the file when it reaches it."""


def _check_time(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int [ns], got {type(value).__name__}")
    if not 0 <= value <= _UINT64_MAX:
        raise ValueError(f"{name} = {value} is outside MCAP's uint64 range")
    return value


def _check_topic(topic: str) -> str:
    if not isinstance(topic, str):
        raise TypeError(f"topic must be a str, got {type(topic).__name__}")
    if not topic or "\x00" in topic:
        raise ValueError(f"topic {topic!r} must be non-empty and contain no NUL")
    return topic


def _fsync_directory(path: Path) -> None:
    """Makes the new file's name durable too: a power loss could otherwise lose the file."""
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ScanRecorder:
    """Writes one scan's MCAP on its own thread from a bounded queue; put() never blocks the caller.

    ``put_bridge``/``put_json`` validate and snapshot their input in the caller's thread (so a bad
    message raises there, at once, and never reaches the writer), then enqueue without waiting.
    They return False when the queue is full; the caller should raise a fault (the recorder fell
    behind, messages are missing). A topic is bound to the schema of its first message.

    Use as a context manager or call :meth:`close`; a recorder never closed (the process killed)
    leaves a file readable up to its last sync.
    """

    def __init__(
        self,
        path: Path,
        metadata: Mapping[str, str] | None = None,
        flush_period_s: float = 1.0,
        queue_size: int = 10000,
        *,
        chunk_size_bytes: int = 1 << 20,
    ) -> None:
        if not (isinstance(flush_period_s, int | float) and 0 < flush_period_s < math.inf):
            raise ValueError(f"flush_period_s must be > 0 and finite, got {flush_period_s!r}")
        if not (isinstance(queue_size, int) and queue_size >= 1):
            raise ValueError(f"queue_size must be an int >= 1, got {queue_size!r}")
        if not (isinstance(chunk_size_bytes, int) and chunk_size_bytes >= 1):
            raise ValueError(f"chunk_size_bytes must be an int >= 1, got {chunk_size_bytes!r}")
        meta = dict(metadata or {})
        for key, value in meta.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str, got {key!r}: {value!r}")
        self.path = Path(path)
        self.flush_period_s = float(flush_period_s)
        try:
            # "x": a recording is evidence of a scan; never overwrite one by accident.
            self._stream = open(self.path, "xb")
        except FileExistsError as exc:
            raise RecordingError(f"{self.path} exists: recordings are never overwritten") from exc
        except OSError as exc:
            raise RecordingError(f"cannot create {self.path}: {exc.strerror}") from exc
        self._writer = Writer(
            self._stream, chunk_size=chunk_size_bytes, compression=CHUNK_COMPRESSION
        )
        # No "ros2" profile: it would require every channel to be CDR, and ours mix in JSON.
        self._writer.start(
            profile="", library=f"octscan {octscan.__version__}; {LIBRARY_IDENTIFIER}"
        )
        if meta:
            self._writer.add_metadata(METADATA_NAME, meta)
        # The header and metadata are durable before the first message, and so is the file's name.
        self._stream.flush()
        os.fsync(self._stream.fileno())
        _fsync_directory(self.path)

        self._queue: queue.Queue[_Entry | object] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        """Guards the caller side: closed flag, topic bindings, accepted/dropped counters."""
        self._closed = False
        self._topics: dict[str, tuple[str, str]] = {}
        self._accepted = 0
        self._dropped = 0
        self._stats_lock = threading.Lock()
        """Guards the writer side's counters, which the writer thread alone changes."""
        self._written = self._synced = self._syncs = 0
        self._bytes_synced = self._stream.tell()
        self._last_sync_s: float | None = None
        self._max_sync_s = 0.0
        self._error: BaseException | None = None
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="octscan-recorder", daemon=True)
        self._thread.start()

    # ----- caller side -----

    def put_bridge(
        self,
        topic: str,
        type_name: str,
        cdr_payload: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> bool:
        """Queue a protocol message as the bridge sent it (CDR, encapsulation header included).

        ``type_name`` is the ``.msg`` name (``"JointState"``); ``log_time_ns`` when the service
        received it (``time.time_ns()``, so viewers show dates); ``publish_time_ns`` the sender's
        ``header.stamp_ns`` if known (default: the log time); ``sequence`` its ``header.seq``
        (kept modulo 2**32, MCAP's width). Returns False if the queue is full.
        """
        _check_topic(topic)
        if type_name not in messages.MESSAGE_TYPES:
            raise ValueError(
                f"{topic}: {type_name!r} is not a protocol message; "
                f"known: {sorted(messages.MESSAGE_TYPES)}"
            )
        if not isinstance(cdr_payload, bytes | bytearray | memoryview):
            raise TypeError(f"{topic}: cdr_payload must be bytes, got {type(cdr_payload).__name__}")
        data = bytes(cdr_payload)  # a snapshot: the caller may reuse its buffer
        if len(data) < 4 or data[:2] != cdr.ENCAPSULATION_CDR_LE[:2]:
            raise ValueError(
                f"{topic}: payload does not start with the CDR little-endian encapsulation 00 01"
            )
        _check_time("log_time_ns", log_time_ns)
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        _check_time("publish_time_ns", publish)
        if isinstance(sequence, bool) or not isinstance(sequence, int) or sequence < 0:
            raise ValueError(f"{topic}: sequence must be an int >= 0, got {sequence!r}")
        entry = _Entry(
            topic,
            SCHEMA_PREFIX + type_name,
            MessageEncoding.CDR,
            data,
            log_time_ns,
            publish,
            sequence & _UINT32_MAX,
        )
        return self._enqueue(entry)

    def put_json(
        self,
        topic: str,
        data: Mapping[str, Any],
        log_time_ns: int,
        *,
        schema_name: str = DEFAULT_JSON_SCHEMA_NAME,
    ) -> bool:
        """Queue a JSON object (estimates, telemetry, path, events). Returns False if full.

        Serialised here, in the caller's thread: a value JSON cannot hold raises TypeError (NaN
        and infinities ValueError) to the caller, and later changes to ``data`` are not recorded.
        """
        _check_topic(topic)
        if not isinstance(data, Mapping):
            raise TypeError(f"{topic}: data must be a mapping, got {type(data).__name__}")
        if not isinstance(schema_name, str) or not schema_name:
            raise ValueError(f"{topic}: schema_name must be a non-empty str")
        try:
            raw = json.dumps(data, allow_nan=False, separators=(",", ":")).encode()
        except TypeError as exc:
            raise TypeError(f"{topic}: not JSON-serialisable: {exc}") from exc
        except ValueError as exc:
            raise ValueError(f"{topic}: not JSON-serialisable: {exc}") from exc
        _check_time("log_time_ns", log_time_ns)
        entry = _Entry(topic, schema_name, MessageEncoding.JSON, raw, log_time_ns, log_time_ns, 0)
        return self._enqueue(entry)

    def _enqueue(self, entry: _Entry) -> bool:
        with self._lock:
            if self._error is not None:
                raise RecordingError(
                    f"{self.path}: the recorder's writer failed ({self._error!r}); "
                    "the recording ends at its last sync"
                ) from self._error
            if self._closed:
                raise RecordingError(f"{self.path}: the recorder is closed")
            binding = (entry.schema_name, entry.encoding)
            bound = self._topics.setdefault(entry.topic, binding)
            if bound != binding:
                raise ValueError(
                    f"{entry.topic} carries {bound[0]} ({bound[1]}), not {entry.schema_name}"
                )
            try:
                self._queue.put_nowait(entry)
            except queue.Full:
                self._dropped += 1
                return False
            self._accepted += 1
            return True

    @property
    def stats(self) -> RecorderStats:
        with self._lock, self._stats_lock:
            return RecorderStats(
                messages_accepted=self._accepted,
                messages_dropped=self._dropped,
                messages_written=self._written,
                messages_synced=self._synced,
                bytes_synced=self._bytes_synced,
                syncs=self._syncs,
                last_sync_monotonic_s=self._last_sync_s,
                max_sync_duration_s=self._max_sync_s,
            )

    @property
    def error(self) -> BaseException | None:
        """Why the writer thread stopped, if it failed (the file ends at the last sync)."""
        return self._error

    def close(self) -> None:
        """Write what is queued, then the summary and footer; fsync. Idempotent.

        Raises RecordingError if the writer failed (the file is then readable to its last sync).
        """
        with self._lock:
            already = self._closed
            self._closed = True
        if not already:
            while self._thread.is_alive():
                try:  # Blocks only while the writer drains; gives up if the writer died.
                    self._queue.put(_STOP, timeout=0.1)
                    break
                except queue.Full:
                    continue
        self._thread.join()
        if self._error is not None:
            raise RecordingError(
                f"{self.path}: the recorder's writer failed ({self._error!r})"
            ) from self._error

    def __enter__(self) -> ScanRecorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ----- writer thread -----

    def _run(self) -> None:
        try:
            next_sync_s = time.monotonic() + self.flush_period_s
            stopping = False
            while not stopping:
                try:
                    item = self._queue.get(timeout=max(0.0, next_sync_s - time.monotonic()))
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if isinstance(item, _Entry):
                    self._write(item)
                if time.monotonic() >= next_sync_s:
                    sync_start_s = time.monotonic()
                    # Whatever was put before the sync began belongs to it, even when the
                    # writer runs behind the callers.
                    stopping = self._drain(self._queue.qsize())
                    self._sync(final=False)
                    next_sync_s = sync_start_s + self.flush_period_s
            self._sync(final=True)
            self._stream.close()
        except BaseException as exc:  # Reported to put() and close(), never lost.
            self._error = exc
            try:
                self._stream.close()
            except OSError:
                pass

    def _drain(self, limit: int) -> bool:
        """Write up to ``limit`` queued entries without waiting; True if close() was reached."""
        for _ in range(limit):
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return False
            if item is _STOP:
                return True
            if isinstance(item, _Entry):
                self._write(item)
        return False

    def _write(self, entry: _Entry) -> None:
        channel_id = self._channel_ids.get(entry.topic)
        if channel_id is None:
            schema_id = self._schema_ids.get(entry.schema_name)
            if schema_id is None:
                if entry.encoding == MessageEncoding.CDR:
                    text = ros2msg_schema(entry.schema_name.removeprefix(SCHEMA_PREFIX))
                    schema_id = self._writer.register_schema(
                        entry.schema_name, SchemaEncoding.ROS2, text.encode()
                    )
                else:
                    schema_id = self._writer.register_schema(
                        entry.schema_name, SchemaEncoding.JSONSchema, JSON_SCHEMA
                    )
                self._schema_ids[entry.schema_name] = schema_id
            channel_id = self._writer.register_channel(entry.topic, entry.encoding, schema_id)
            self._channel_ids[entry.topic] = channel_id
        self._writer.add_message(
            channel_id,
            log_time=entry.log_time_ns,
            data=entry.data,
            publish_time=entry.publish_time_ns,
            sequence=entry.sequence,
        )
        with self._stats_lock:
            self._written += 1

    def _sync(self, final: bool) -> None:
        """Close the open chunk (final: and write the summary and footer), write, fsync."""
        if not final and self._written == self._synced:
            return  # Nothing new: an idle recorder does not touch the disk.
        start_s = time.monotonic()
        if final:
            self._writer.finish()
        else:
            self._writer.flush()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        end_s = time.monotonic()
        with self._stats_lock:
            self._synced = self._written
            self._bytes_synced = self._stream.tell()
            self._syncs += 1
            self._last_sync_s = end_s
            self._max_sync_s = max(self._max_sync_s, end_s - start_s)


# ----- reading -----


class _ExactBytes(io.BytesIO):
    """A buffer whose short reads raise: a record can never be parsed from missing bytes."""

    def read(self, size: int | None = -1) -> bytes:
        data = super().read(size)
        if size is not None and size >= 0 and len(data) < size:
            raise EndOfFile()
        return data


class _Damage(Exception):
    """A complete record that does not make sense (bad CRC, unknown channel...)."""


def _frames(data: bytes, where: str) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each record of a chunk's content, which must be whole."""
    pos = 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise _Damage(f"{where}: a record header runs past the end")
        opcode, length = struct.unpack_from("<BQ", data, pos)
        pos += 9
        if length > len(data) - pos:
            raise _Damage(f"{where}: a record runs past the end")
        yield opcode, data[pos : pos + length]
        pos += length


def _decompress(chunk: Chunk, require_crc: bool) -> bytes:
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "lz4":
            data = lz4.frame.decompress(chunk.data)
        else:
            raise _Damage(f"chunk compression {chunk.compression!r} is unknown")
    except (zstandard.ZstdError, RuntimeError, ValueError) as exc:  # lz4 raises RuntimeError
        raise _Damage(f"chunk does not decompress: {exc}") from exc
    if len(data) != chunk.uncompressed_size:
        raise _Damage("chunk size differs from its header")
    if chunk.uncompressed_crc == 0 and require_crc:
        raise _Damage("chunk without CRC (zeroed header?)")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Damage("chunk CRC mismatch")
    return bytes(data)


class _Walk:
    """Reads a recording's records in file order, stopping at the first that is incomplete.

    A file octscan wrote (its Header says so) is read strictly: every chunk has a CRC and every
    record's fields fill it exactly, so a zeroed page that mimics "no CRC, empty chunk" stops
    the reading instead of silently skipping a chunk. Other MCAP files are read as the spec
    allows (chunks without CRC, records with trailing fields of a newer version).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.end: Literal["closed", "truncated", "damaged"] = "truncated"
        self.problem: str | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._strict = False

    def _parse(self, opcode: int, body: bytes) -> Iterator[RecordedMessage]:
        stream = ReadDataStream(_ExactBytes(body))
        if opcode == Opcode.HEADER:
            self._strict = Header.read(stream).library.startswith("octscan ")
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            self._schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(stream)
            if channel.schema_id != 0 and channel.schema_id not in self._schemas:
                raise _Damage(f"channel {channel.topic} names an unknown schema")
            self._channels[channel.id] = channel
        elif opcode == Opcode.MESSAGE:
            message = Message.read(stream, len(body))
            channel_or_none = self._channels.get(message.channel_id)
            if channel_or_none is None:
                raise _Damage(f"a message on unknown channel {message.channel_id}")
            schema = self._schemas.get(channel_or_none.schema_id)
            yield RecordedMessage(
                topic=channel_or_none.topic,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                sequence=message.sequence,
                schema_name=schema.name if schema is not None else "",
                encoding=channel_or_none.message_encoding,
                data=bytes(message.data),
            )
        elif opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            self._check_filled(stream, body, "chunk")
            content = _decompress(chunk, require_crc=self._strict)
            # All of a chunk or none of it: parse it whole before yielding.
            inner = [m for op, b in _frames(content, "chunk") for m in self._parse(op, b)]
            yield from inner
            return
        elif opcode == Opcode.METADATA:
            metadata = Metadata.read(stream)
            self.metadata[metadata.name] = dict(metadata.metadata)
        else:
            return  # Indexes, statistics, attachments and unknown records: not needed here.
        self._check_filled(stream, body, Opcode(opcode).name.lower())

    def _check_filled(self, stream: ReadDataStream, body: bytes, what: str) -> None:
        if self._strict and stream.count != len(body):
            raise _Damage(f"a {what} record has {len(body) - stream.count} unexplained bytes")

    def messages(self) -> Iterator[RecordedMessage]:
        with open(self.path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                if MCAP_MAGIC.startswith(magic):
                    self.problem = "the file ends inside the MCAP magic"
                    return
                raise RecordingError(f"{self.path} is not an MCAP file")
            while True:
                head = f.read(9)
                if len(head) < 9:
                    where = "inside a record header" if head else "between records"
                    self.problem = f"the file ends {where}"
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode == 0:
                    self.end, self.problem = "damaged", "opcode 0 (a zero-filled tail?)"
                    return
                # Never trust a length: check it against the file before allocating for it.
                remaining = os.fstat(f.fileno()).st_size - f.tell()
                if length > remaining:
                    self.problem = f"the last record (opcode {opcode:#04x}) is incomplete"
                    return
                body = f.read(length)
                if len(body) < length:
                    self.problem = "the last record is incomplete"
                    return
                if opcode == Opcode.FOOTER:
                    if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                        self.end, self.problem = "closed", None
                    else:
                        self.problem = "the file ends inside the final magic"
                    return
                try:
                    parsed = list(self._parse(opcode, body))
                except (_Damage, McapError, ValueError, struct.error) as exc:
                    self.end, self.problem = "damaged", str(exc) or type(exc).__name__
                    return
                yield from parsed


def read_recording(path: Path) -> Iterator[RecordedMessage]:
    """The messages of a recording in the order they were put, with their times.

    Works on an unfinished file (a killed writer, a recording in progress): yields every message
    of the complete, consistent prefix and stops, without raising, at the first record that is
    cut off or does not check out (a chunk's CRC); the messages of a chunk come all or not at
    all. Raises RecordingError only for a file that is not an MCAP at all.
    """
    yield from _Walk(Path(path)).messages()


def _summary_from_walk(path: Path) -> RecordingSummary:
    walk = _Walk(path)
    topics: dict[str, TopicSummary] = {}
    count = 0
    start: int | None = None
    end: int | None = None
    for msg in walk.messages():
        count += 1
        topic = topics.setdefault(
            msg.topic, TopicSummary(count=0, schema_name=msg.schema_name, encoding=msg.encoding)
        )
        topic["count"] += 1
        start = msg.log_time_ns if start is None else min(start, msg.log_time_ns)
        end = msg.log_time_ns if end is None else max(end, msg.log_time_ns)
    return RecordingSummary(
        closed_cleanly=walk.end == "closed",
        end=walk.end,
        problem=walk.problem,
        message_count=count,
        start_time_ns=start,
        end_time_ns=end,
        topics=topics,
        metadata=walk.metadata,
    )


def _summary_from_footer(path: Path) -> RecordingSummary | None:
    """The summary section's statistics, without reading the data; None if unusable."""
    with open(path, "rb") as f:
        f.seek(0, io.SEEK_END)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return None
        f.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if f.read() != MCAP_MAGIC:
            return None
        f.seek(0)
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            stats = summary.statistics
            topics: dict[str, TopicSummary] = {}
            for channel_id, n in sorted(stats.channel_message_counts.items()):
                channel = summary.channels[channel_id]
                schema = summary.schemas.get(channel.schema_id)
                topics[channel.topic] = TopicSummary(
                    count=n,
                    schema_name=schema.name if schema is not None else "",
                    encoding=channel.message_encoding,
                )
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, KeyError, ValueError, struct.error, EOFError):
            return None
    has_messages = stats.message_count > 0
    return RecordingSummary(
        closed_cleanly=True,
        end="closed",
        problem=None,
        message_count=stats.message_count,
        start_time_ns=stats.message_start_time if has_messages else None,
        end_time_ns=stats.message_end_time if has_messages else None,
        topics=topics,
        metadata=metadata,
    )


def recording_summary(path: Path) -> RecordingSummary:
    """Topics with counts, time range, metadata, and whether the file was closed cleanly.

    A cleanly closed recording is summarised from its summary section (fast, whatever its size);
    an unfinished one by reading it as :func:`read_recording` does.
    """
    path = Path(path)
    return _summary_from_footer(path) or _summary_from_walk(path)
