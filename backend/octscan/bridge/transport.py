"""Zenoh sessions and typed streams: the only module that touches zenoh.

- :func:`open_session` opens a session from :class:`SessionSettings` (:func:`session_settings`
  gives them from a :class:`~octscan.config.Config`'s ``bridge`` section): peer mode on
  loopback with multicast scouting off by default, or a zenoh JSON5 file (router, several hosts,
  TLS, access control; configs/zenoh/).
- :class:`TypedPublisher` numbers, stamps and CDR-encodes one stream's messages with the stream's
  QoS from :data:`octscan.bridge.keys.STREAMS`.
- :class:`StreamCache` subscribes to one stream: it keeps the latest decoded message, counts what
  arrived and what was rejected (undecodable, other protocol version), and measures the rate and
  the age of the stream. Callbacks run on zenoh's threads and must be short.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import zenoh

from octscan.bridge import cdr, keys
from octscan.bridge.acl import access_control
from octscan.bridge.messages import PROTOCOL_VERSION, Envelope
from octscan.bridge.ordering import Ordering
from octscan.bridge.pki import TlsFiles, ensure_user_pki
from octscan.config import Config, user_config_dir
from octscan.errors import ConfigError
from octscan.realtime import raise_thread_priority

M = TypeVar("M")

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "background": zenoh.Priority.BACKGROUND,
}


@dataclass(frozen=True)
class SessionSettings:
    """How to join the zenoh network."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str = ""
    """A zenoh JSON5 configuration that replaces everything above when set."""
    tls: TlsFiles | None = None
    """Mutual TLS on every link (the endpoints must be ``tls/...``); None: as the endpoints say."""


def session_settings(config: Config, role: str) -> SessionSettings:
    """The bridge listens on ``bridge.endpoint``; the backend connects to it.

    ``role`` is "bridge" (the twin's bridge-sim, or a lab's bridge) or anything else for the
    side that connects (``sim run`` over zenoh, the service, tests and benches).
    """
    b = config.bridge
    if b.zenoh_config:
        return SessionSettings(config_file=b.zenoh_config)
    tls = tls_files(config, role)
    if role == "bridge":
        return SessionSettings(listen=(b.endpoint,), tls=tls)
    return SessionSettings(connect=(b.endpoint,), tls=tls)


def tls_files(config: Config, role: str) -> TlsFiles | None:
    """The certificate files of ``role``, or None on a plain ``tcp/`` bus.

    TLS is on when ``bridge.endpoint`` is ``tls/...``: with the certificates of
    ``bridge.tls_dir``, or, when that is empty, the user's own set (``<user config dir>/tls``,
    made on first use: :func:`~octscan.bridge.pki.ensure_user_pki`).
    ``role``: "bridge", "web"; any other (the controller's, a scripted client's) "controller".
    """
    b = config.bridge
    if not b.endpoint.startswith("tls/"):
        if b.tls_dir:
            raise ConfigError("bridge.endpoint", f"{b.endpoint} is not TLS: with bridge.tls_dir "
                              "set, use tls/HOST:PORT")  # fmt: skip
        return None
    own = role if role in ("bridge", "web") else "controller"
    if b.tls_dir:
        files = TlsFiles.of(b.tls_dir, own)
        if files.missing():
            raise ConfigError("bridge.tls_dir", f"missing {', '.join(files.missing())}")
        return files
    try:
        directory = ensure_user_pki(
            user_config_dir() / "tls", log=lambda line: print(f"octscan: {line}", file=sys.stderr)
        )
    except OSError as exc:
        raise ConfigError("bridge.tls_dir", f"cannot make this host's certificates: {exc}") from exc
    return TlsFiles.of(directory, own)


def zenoh_config(settings: SessionSettings) -> zenoh.Config:
    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            raise ConfigError("bridge.zenoh_config", f"no such file: {path}")
        try:
            return zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own error type with the parser's message
            raise ConfigError("bridge.zenoh_config", f"{path}: {exc}") from exc
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.tls is not None:
        t = settings.tls
        tls = {"root_ca_certificate": str(t.ca), "enable_mtls": True,
               "listen_certificate": str(t.certificate), "listen_private_key": str(t.key),
               "connect_certificate": str(t.certificate), "connect_private_key": str(t.key),
               "verify_name_on_connect": True, "close_link_on_expiration": True}  # fmt: skip
        conf.insert_json5("transport/link/tls", json.dumps(tls))
        conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        if t.role:
            conf.insert_json5("access_control", json.dumps(access_control(t.role)))
    if settings.connect:
        # Keep trying: the other side may start later or restart.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
        # Retry every 0.1 s at first and at least every second: a bridge that (re)starts is
        # reached within a second, not after zenoh's default back-off of several seconds.
        conf.insert_json5(
            "connect/retry",
            '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}',
        )
    return conf


def open_session(settings: SessionSettings) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(settings))
    except ConfigError:
        raise
    except Exception as exc:
        endpoints = ", ".join(settings.listen + settings.connect) or "no endpoint"
        raise ConfigError("bridge.endpoint", f"cannot open zenoh ({endpoints}): {exc}") from exc


def now_ns() -> int:
    return time.time_ns()


class TypedPublisher(Generic[M]):
    """Publishes one stream: sets ``header.seq`` (+1 per message) and, unless given, the stamp."""

    def __init__(self, session: zenoh.Session, robot: str, suffix: str) -> None:
        stream = keys.STREAM_BY_SUFFIX[suffix]
        self.key = keys.key(robot, suffix)
        self.stream = stream
        self._publisher = session.declare_publisher(
            self.key,
            priority=_PRIORITY[stream.priority],
            congestion_control=(
                zenoh.CongestionControl.DROP
                if stream.drop_when_congested
                else zenoh.CongestionControl.BLOCK
            ),
            reliability=zenoh.Reliability.RELIABLE
            if stream.reliable
            else zenoh.Reliability.BEST_EFFORT,
            express=stream.express,
        )
        self._lock = threading.Lock()
        self.next_seq = 0

    def publish(self, msg: M, stamp_ns: int | None = None) -> int:
        """Send ``msg`` (its header is overwritten); returns the seq it was given."""
        with self._lock:
            seq = self.next_seq
            self.next_seq += 1
            msg.header = Envelope(  # type: ignore[attr-defined]
                seq=seq, stamp_ns=now_ns() if stamp_ns is None else stamp_ns
            )
            self._publisher.put(cdr.encode(msg))  # type: ignore[arg-type]
        return seq

    def has_subscribers(self) -> bool:
        """Whether any subscriber on the network matches this stream now."""
        # zenoh-python returns a MatchingStatus (its stubs say bool): accept both.
        status = self._publisher.matching_status
        return bool(getattr(status, "matching", status))

    def close(self) -> None:
        self._publisher.undeclare()


@dataclass
class StreamStats:
    """What a :class:`StreamCache` has seen [counts, Hz, s]."""

    key: str
    received: int
    rejected_malformed: int
    rejected_version: int
    rate_hz: float
    age_s: float
    """Seconds since the last accepted message; inf before the first."""
    last_seq: int
    rejected_stale: int = 0
    """Out of order: seq not above the last one's, or stamp_ns older (``ordered`` streams)."""


class StreamCache(Generic[M]):
    """Latest value of one stream, with counts, rate and age; optional per-message callback."""

    RATE_WINDOW_S = 1.0

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        suffix: str,
        message_type: type[M],
        on_message: Callable[[M], None] | None = None,
        any_version: bool = False,
        on_raw: Callable[[M, bytes], None] | None = None,
        ordered: bool = False,
        urgent: bool = False,
    ) -> None:
        """``on_raw(message, payload)`` also gets the bytes as they came (a recorder's).

        ``urgent``: the thread zenoh delivers this stream's messages on (one per subscriber) is
        raised to the real-time priority at the first message, where allowed
        (:func:`octscan.realtime.raise_thread_priority`): a control loop's clock.

        ``ordered``: a message is taken only in a window after the last one taken (seq above it
        by at most ``SEQ_WINDOW``, stamp not older and at most ``STAMP_WINDOW_NS`` newer:
        :class:`~octscan.bridge.ordering.Ordering`), else rejected and counted
        (``rejected_stale``): a replayed, duplicated, reordered or forged sample (one with a
        seq far ahead) never becomes the latest measurement, nor keeps the real ones out.
        """
        self.ordered = ordered
        self._raise_priority = urgent
        self.rejected_stale = 0
        self._ordering = Ordering()
        self.key = keys.key(robot, suffix)
        self.suffix = suffix
        self.message_type = message_type
        self._on_message = on_message
        self._on_raw = on_raw
        self._cond = threading.Condition()
        self._latest: M | None = None
        self._times: deque[float] = deque()
        self._last_time = -1.0
        self.received = 0
        self.rejected_malformed = 0
        self.rejected_version = 0
        self.last_error = ""
        self.last_seq = -1
        key_expr = keys.any_version_key(robot, suffix) if any_version else self.key
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._raise_priority:
            self._raise_priority = False
            raise_thread_priority()
        version = keys.version_of_key(str(sample.key_expr))
        if version != PROTOCOL_VERSION:
            with self._cond:
                self.rejected_version += 1
                self.last_error = f"key version v{version} on {sample.key_expr}"
            return
        payload = sample.payload.to_bytes()
        try:
            msg = cdr.decode(self.message_type, payload)
        except cdr.ProtocolError as exc:
            with self._cond:
                self.rejected_malformed += 1
                self.last_error = str(exc)
            return
        header = msg.header  # type: ignore[attr-defined]
        if header.protocol_version != PROTOCOL_VERSION:
            with self._cond:
                self.rejected_version += 1
                self.last_error = f"protocol_version {header.protocol_version}"
            return
        t = time.monotonic()
        with self._cond:
            if self.ordered and (why := self._ordering.offer(header.seq, header.stamp_ns)):
                self.rejected_stale += 1
                self.last_error = why
                return
            self._latest = msg
            self.received += 1
            self.last_seq = header.seq
            self._last_time = t
            self._times.append(t)
            while self._times and self._times[0] < t - self.RATE_WINDOW_S:
                self._times.popleft()
            self._cond.notify_all()
        if self._on_message is not None:
            self._on_message(msg)
        if self._on_raw is not None:
            self._on_raw(msg, payload)

    def latest(self) -> M | None:
        with self._cond:
            return self._latest

    def age_s(self) -> float:
        """Seconds since the last accepted message (inf before the first): cheap, per step."""
        with self._cond:
            return time.monotonic() - self._last_time if self._last_time >= 0 else float("inf")

    def source_restarted(self) -> None:
        """The source (re)appeared: it numbers from 0 again and its order starts over."""
        with self._cond:
            self.last_seq = -1
            self._ordering.reset()

    def wait_for_seq(
        self, seq: int, timeout_s: float, until: Callable[[], bool] | None = None
    ) -> M | None:
        """Block until a message with header.seq >= seq arrived; the latest one, or None.

        ``until``: a condition that ends the wait early (None returned) when it holds at a
        :meth:`wake`; whoever makes it true calls :meth:`wake`.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.last_seq < seq:
                left = deadline - time.monotonic()
                if left <= 0 or (until is not None and until()):
                    return None
                self._cond.wait(left)
            return self._latest

    def wake(self) -> None:
        """Wake the threads waiting on this stream, to look at their ``until`` again."""
        with self._cond:
            self._cond.notify_all()

    def wait_for_next(self, timeout_s: float) -> M | None:
        """Block until a message newer than the current latest arrives."""
        with self._cond:
            seen = self.received
            deadline = time.monotonic() + timeout_s
            while self.received == seen:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._latest

    def stats(self) -> StreamStats:
        t = time.monotonic()
        with self._cond:
            while self._times and self._times[0] < t - self.RATE_WINDOW_S:
                self._times.popleft()
            return StreamStats(
                key=self.key,
                received=self.received,
                rejected_malformed=self.rejected_malformed,
                rejected_version=self.rejected_version,
                rate_hz=len(self._times) / self.RATE_WINDOW_S,
                age_s=t - self._last_time if self._last_time >= 0 else float("inf"),
                last_seq=self.last_seq,
                rejected_stale=self.rejected_stale,
            )

    def close(self) -> None:
        self._subscriber.undeclare()


def decode_reply(reply: Any, message_type: type[M]) -> M:
    """The message of a zenoh query reply; ProtocolError for an error reply or a bad payload."""
    if reply.ok is None:
        raise cdr.ProtocolError(f"error reply: {reply.err.payload.to_string()}")
    return cdr.decode(message_type, reply.ok.payload.to_bytes())


class NewestTaker(Generic[M]):
    """Takes a stream's newest message at most once.

    A reader slower than the stream (a control loop at 50 Hz, frames at 30 Hz) gets the newest
    each time and skips what it missed.
    """

    def __init__(self, cache: StreamCache[M] | None, last_seq: int = -1) -> None:
        self.cache = cache
        self.last_seq = last_seq
        """header.seq of the message taken last (-1 before the first)."""

    def take(self) -> M | None:
        """The newest message if it was not taken yet, else None."""
        message = None if self.cache is None else self.cache.latest()
        if message is None or message.header.seq <= self.last_seq:  # type: ignore[attr-defined]
            return None
        self.last_seq = int(message.header.seq)  # type: ignore[attr-defined]
        return message
