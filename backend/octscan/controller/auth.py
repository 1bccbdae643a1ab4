"""Requests to the controller are signed: only a web process holding the key moves the robot.

The web process and the controller share a secret (``controller.key_file``, 32 random bytes,
hex, mode 0600). Each request is a JSON body ``{"op", "args", "time_s", "nonce"}``; its
HMAC-SHA256 under the key travels as the query's attachment. The controller refuses a request
whose signature does not verify, whose time is further than ``controller.request_max_age_s``
from its own clock, or whose nonce it has seen (a replay). zenoh access control and TLS
(configs/zenoh/secure/) guard the bus itself; this guards the controller's door on any bus.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

from octscan.config import Config, user_config_dir
from octscan.errors import OctscanError

KEY_BYTES = 32


class RequestNotAuthentic(OctscanError):
    """A request to the controller with no valid signature, too old, or replayed."""


def key_file(config: Config) -> Path:
    """``controller.key_file``, or ``<user config dir>/controller.key``."""
    configured = config.controller.key_file
    return Path(configured) if configured else user_config_dir() / "controller.key"


def load_or_create_key(path: Path) -> bytes:
    """The key in ``path``; a new random one written there (mode 0600) when it has none."""
    try:
        text = path.read_text().strip()
    except FileNotFoundError:
        text = ""
    except OSError as exc:
        raise OctscanError(f"controller.key_file: cannot read {path}: {exc.strerror}") from exc
    if text:
        try:
            key = bytes.fromhex(text)
        except ValueError:
            raise OctscanError(f"controller.key_file: {path} does not hold a hex key") from None
        if len(key) < 16:
            raise OctscanError(f"controller.key_file: {path} holds under 16 bytes")
        return key
    key = secrets.token_bytes(KEY_BYTES)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    try:
        os.link(tmp, path)  # never replaces a key another process wrote meanwhile
    except FileExistsError:
        tmp.unlink(missing_ok=True)
        return load_or_create_key(path)
    tmp.unlink(missing_ok=True)
    return key


def sign(key: bytes, op: str, args: dict[str, Any]) -> tuple[bytes, bytes]:
    """A request's body and its signature (the query's payload and attachment)."""
    body = json.dumps(
        {"op": op, "args": args, "time_s": time.time(), "nonce": secrets.token_hex(12)},
        separators=(",", ":"),
    ).encode()
    return body, hmac.new(key, body, hashlib.sha256).hexdigest().encode()


class Verifier:
    """Checks signed requests: signature, age, and that no nonce comes twice."""

    def __init__(self, key: bytes, max_age_s: float) -> None:
        self._key = key
        self.max_age_s = max_age_s
        self._seen: OrderedDict[str, float] = OrderedDict()
        self._lock = threading.Lock()

    def verify(self, body: bytes, signature: bytes | None) -> tuple[str, dict[str, Any]]:
        """The request's op and args; RequestNotAuthentic names what is wrong."""
        if not signature:
            raise RequestNotAuthentic("unsigned request")
        expected = hmac.new(self._key, body, hashlib.sha256).hexdigest().encode()
        if not hmac.compare_digest(expected, bytes(signature)):
            raise RequestNotAuthentic("bad signature (is controller.key_file the same?)")
        try:
            data = json.loads(body)
            op, args = str(data["op"]), dict(data["args"])
            sent_s, nonce = float(data["time_s"]), str(data["nonce"])
        except (ValueError, KeyError, TypeError) as exc:
            raise RequestNotAuthentic(f"malformed request: {exc}") from exc
        now = time.time()
        if abs(now - sent_s) > self.max_age_s:
            raise RequestNotAuthentic(
                f"request {now - sent_s:+.1f} s old (controller.request_max_age_s "
                f"{self.max_age_s:g}): are the hosts' clocks apart?"
            )
        with self._lock:
            if nonce in self._seen:
                raise RequestNotAuthentic("replayed request")
            self._seen[nonce] = sent_s
            while self._seen and next(iter(self._seen.values())) < now - self.max_age_s:
                self._seen.popitem(last=False)
            while len(self._seen) > 100_000:
                self._seen.popitem(last=False)
        return op, args
