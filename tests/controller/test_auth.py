"""Requests to the controller are signed: a wrong key, an old request or a replay is refused."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from octscan.controller.auth import RequestNotAuthentic, Verifier, load_or_create_key, sign
from octscan.errors import OctscanError


def test_a_signed_request_verifies_once_and_names_its_op() -> None:
    key = os.urandom(32)
    verifier = Verifier(key, max_age_s=30.0)
    body, signature = sign(key, "start", {"x": 1})
    assert verifier.verify(body, signature) == ("start", {"x": 1})
    with pytest.raises(RequestNotAuthentic, match="replayed"):
        verifier.verify(body, signature)


def test_another_key_a_changed_body_or_no_signature_is_refused() -> None:
    key = os.urandom(32)
    verifier = Verifier(key, max_age_s=30.0)
    body, _ = sign(os.urandom(32), "estop_reset", {})
    with pytest.raises(RequestNotAuthentic, match="bad signature"):
        verifier.verify(body, sign(os.urandom(32), "estop_reset", {})[1])
    body, signature = sign(key, "abort", {})
    forged = body.replace(b'"abort"', b'"start"')
    with pytest.raises(RequestNotAuthentic, match="bad signature"):
        verifier.verify(forged, signature)
    with pytest.raises(RequestNotAuthentic, match="unsigned"):
        verifier.verify(body, None)


def test_a_request_older_than_the_window_is_refused() -> None:
    key = os.urandom(32)
    verifier = Verifier(key, max_age_s=5.0)
    import hashlib
    import hmac

    old = json.dumps({"op": "start", "args": {}, "time_s": time.time() - 60, "nonce": "a"}).encode()
    signature = hmac.new(key, old, hashlib.sha256).hexdigest().encode()
    with pytest.raises(RequestNotAuthentic, match="old"):
        verifier.verify(old, signature)


def test_the_key_file_is_made_private_once_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "octscan" / "controller.key"
    key = load_or_create_key(path)
    assert len(key) == 32 and (path.stat().st_mode & 0o777) == 0o600
    assert load_or_create_key(path) == key
    path.write_text("not hex\n")
    with pytest.raises(OctscanError, match="controller.key_file"):
        load_or_create_key(path)
