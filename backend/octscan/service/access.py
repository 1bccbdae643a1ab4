"""Who may do what: bearer tokens with roles, and the single control lease.

Roles, each including the ones before it:

- ``viewer``: the streams and every GET;
- ``operator``: the path, start, resume and abort — only while holding the control lease;
- ``admin``: the configuration.

Any authenticated user may pause and E-stop, lease or not. An unauthenticated client can do
nothing (401; a WebSocket is closed with 1008 at the handshake).

Tokens are random strings handed to people; the service keeps only their SHA-256, in a JSON
file (``service.auth.tokens_file``): ``{"tokens": [{"name": "...", "role": "operator",
"sha256": "..."}]}``. ``octscan demo`` creates an operator token for the local user and stores
it in the user's config directory (:func:`user_token_file`), where the CLI and the Python client
find it.

Names are unique in a store (a second token of a name is refused): a name is what people see.
Identities are the tokens': a principal's ``id`` is the first hex digits of its token's SHA-256,
and the lease and the dead-man are keyed by it, so a viewer named like the operator holds
nothing of the operator's.

The lease: one holder at a time (a token's identity). Taking a lease another holds needs
``takeover``. A console takes it with its dead-man enable signal: a running scan pauses when
the signal stops for ``service.auth.enable_timeout_s`` (the runtime).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import threading
import time
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any

from octscan.config import user_config_dir
from octscan.errors import OctscanError


class Role(IntEnum):
    VIEWER = 1
    OPERATOR = 2
    ADMIN = 3

    @classmethod
    def parse(cls, name: str) -> Role:
        try:
            return cls[name.upper()]
        except KeyError:
            raise OctscanError(f"unknown role {name!r}: viewer, operator or admin") from None


@dataclass(frozen=True)
class Principal:
    """An authenticated client: the token's name, role and identity (its hash's first digits)."""

    name: str
    role: Role
    id: str = ""
    """:func:`token_id` of its token (what the lease is keyed by); unique per token."""


TOKEN_BYTES = 24
"""Random bytes in a new token (32 URL-safe characters)."""


def new_token() -> str:
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


ID_HEX_DIGITS = 16
"""A principal's id: this many hex digits of its token's SHA-256 (64 bits: no collisions among
a lab's tokens; the token itself stays 192 random bits, the id tells nothing usable of it)."""


def token_id(sha256: str) -> str:
    """The identity of the token whose SHA-256 (hex) is ``sha256``."""
    return sha256[:ID_HEX_DIGITS]


def user_token_file() -> Path:
    """Where ``octscan demo`` keeps the local user's token, and the CLI and client look for it."""
    return user_config_dir() / "token"


def find_token(explicit: str | None = None) -> str | None:
    """The token to send: ``explicit`` (``--token``), ``$OCTSCAN_TOKEN``, or the user's file."""
    if explicit:
        return explicit
    env = os.environ.get("OCTSCAN_TOKEN")
    if env:
        return env
    path = user_token_file()
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return text or None


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner may read (0600), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


class TokenStore:
    """The known tokens, by hash, from a JSON file (created empty when missing)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._entries: dict[str, Principal] = {}
        self.reload()

    def _reload_if_changed(self) -> None:
        """Tokens added by ``octscan token add`` while the service runs count at once."""
        try:
            mtime = self.path.stat().st_mtime_ns
        except OSError:
            mtime = None
        if mtime != self._mtime:
            try:
                self.reload()
            except OctscanError:
                pass  # a file being written: keep the tokens known so far

    def reload(self) -> None:
        try:
            self._mtime: int | None = self.path.stat().st_mtime_ns
        except OSError:
            self._mtime = None
        if not self.path.is_file():
            entries: dict[str, Principal] = {}
        else:
            try:
                data = json.loads(self.path.read_text())
                entries = {
                    str(e["sha256"]): Principal(str(e["name"]), Role.parse(str(e["role"])),
                                                token_id(str(e["sha256"])))
                    for e in data.get("tokens", [])
                }  # fmt: skip
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
                raise OctscanError(f"{self.path}: not a tokens file ({exc})") from None
        with self._lock:
            self._entries = entries

    def add(self, name: str, role: Role, replace: bool = False) -> str:
        """Create a token for ``name``; the token itself (only its hash is kept).

        Names are unique: a name already given is refused (OctscanError), unless ``replace``,
        which revokes the token that had it (the local user's lost token, say).
        """
        name = name.strip()
        if not name:
            raise OctscanError("a token needs a name (who holds it)")
        token = new_token()
        h = token_hash(token)
        self._reload_if_changed()
        with self._lock:
            taken = [k for k, p in self._entries.items() if p.name == name]
            if taken and not replace:
                raise OctscanError(f"a token named {name!r} exists already: names are unique "
                                   f"(choose another, or revoke that one first)")  # fmt: skip
            for k in taken:
                del self._entries[k]
            self._entries[h] = Principal(name, role, token_id(h))
            data = {"tokens": [{"name": p.name, "role": p.role.name.lower(), "sha256": h}
                               for h, p in self._entries.items()]}  # fmt: skip
        _write_private(self.path, json.dumps(data, indent=2) + "\n")
        return token

    def check(self, token: str | None) -> Principal | None:
        if not token:
            return None
        self._reload_if_changed()
        h = token_hash(token)
        with self._lock:
            for known, principal in self._entries.items():
                if hmac.compare_digest(known, h):
                    return principal
        return None

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)


def ensure_user_token(store: TokenStore, name: str = "local operator") -> tuple[str, bool]:
    """The local user's operator token: the stored one if the store knows it, else a new one.

    Returns (token, created); a new token is written to :func:`user_token_file` (0600).
    """
    path = user_token_file()
    try:
        existing = path.read_text().strip()
    except OSError:
        existing = ""
    if existing:
        principal = store.check(existing)
        if principal is not None and principal.role >= Role.OPERATOR:
            return existing, False
    token = store.add(name, Role.OPERATOR, replace=True)  # the lost one no longer admits
    _write_private(path, token + "\n")
    return token, True


class LeaseRefused(OctscanError):
    """Someone else holds the control lease (409), or none is held by the caller (403)."""

    def __init__(self, message: str, status_code: int = 409) -> None:
        super().__init__(message)
        self.status_code = status_code


class ControlLease:
    """The single control lease: who may move the robot now (keyed by the token's identity).

    A lease taken with ``deadman`` (the console's) expects the holder's enable signal; the
    runtime pauses a running scan when the last one is older than ``enable_timeout_s``. A
    headless script takes it without: it holds until released or taken over.
    """

    def __init__(self, enable_timeout_s: float, page_stall_s: float = 2.0) -> None:
        self.enable_timeout_s = enable_timeout_s
        self.page_stall_s = page_stall_s
        self._lock = threading.Lock()
        self._holder: str | None = None
        """The holder's name (what people see)."""
        self._holder_key: str | None = None
        """The holder's identity (:func:`_key`): what every check compares."""
        self._deadman = False
        self._enabled_at = 0.0
        self.takeovers = 0

    def acquire(
        self, who: Principal, takeover: bool = False, deadman: bool = False
    ) -> dict[str, Any]:
        with self._lock:
            holder, key = self._holder, _key(who)
            held_by_other = self._holder_key is not None and self._holder_key != key
            if held_by_other and not takeover:
                raise LeaseRefused(
                    f"the control lease is held by {holder!r}: take it over explicitly "
                    '(POST /api/lease {"takeover": true})'
                )
            if held_by_other:
                self.takeovers += 1
            self._holder, self._holder_key = who.name, key
            self._deadman = deadman
            self._enabled_at = time.monotonic()
            return self._state()

    def release(self, who: Principal) -> dict[str, Any]:
        with self._lock:
            if self._holder_key == _key(who):
                self._holder = self._holder_key = None
            return self._state()

    def enable(self, who: Principal) -> bool:
        """The holder's enable signal; False if ``who`` does not hold the lease."""
        with self._lock:
            if self._holder_key != _key(who):
                return False
            self._enabled_at = time.monotonic()
            return True

    def require(self, who: Principal) -> None:
        """Raise unless ``who`` holds the lease now."""
        with self._lock:
            holder, key = self._holder, self._holder_key
        if key is None:
            raise LeaseRefused("take the control lease first (POST /api/lease)", 403)
        if key != _key(who):
            raise LeaseRefused(f"the control lease is held by {holder!r}", 403)

    def holds(self, who: Principal) -> bool:
        """``who`` (this token, not this name) holds the lease now."""
        with self._lock:
            return self._holder_key is not None and self._holder_key == _key(who)

    def holder(self) -> str | None:
        """The holder's name (None: nobody)."""
        with self._lock:
            return self._holder

    def free_reason(self) -> str:
        return "no one holds the control lease"

    def enable_lost(self) -> bool:
        """A deadman lease whose enable signal is older than ``enable_timeout_s``."""
        with self._lock:
            return (
                self._holder is not None
                and self._deadman
                and time.monotonic() - self._enabled_at > self.enable_timeout_s
            )

    def state(self) -> dict[str, Any]:
        with self._lock:
            return self._state()

    def _state(self) -> dict[str, Any]:
        age = None if self._holder is None else time.monotonic() - self._enabled_at
        return {"holder": self._holder, "holder_id": self._holder_key, "deadman": self._deadman,
                "enable_age_s": age, "enable_timeout_s": self.enable_timeout_s,
                "page_stall_s": self.page_stall_s}  # fmt: skip


def _key(who: Principal) -> str:
    """What the lease compares: the token's identity (a principal without one: its name)."""
    return who.id or f"name:{who.name}"
