"""Hypothesis on the protocol's decoders: any bytes either decode or raise ProtocolError.

A bridge and the service decode whatever arrives on the bus; a payload that is cut, bit-flipped,
lengthened or random must be refused with the protocol's error (counted as malformed), never
crash the decoder with another exception, never hang. Mutations start from the shared test
vectors (every message type), so they reach deep into each layout.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from octscan.bridge import cdr, generate
from octscan.bridge import messages as msg

VECTORS = {
    doc["message"].rsplit("/", 1)[-1]: [bytes.fromhex(v["cdr_hex"]) for v in doc["vectors"]]
    for doc in (json.loads(p.read_text()) for p in sorted(generate.VECTORS_DIR.glob("*.json")))
    if "message" in doc
}
TYPES = {name: getattr(msg, name) for name in VECTORS if hasattr(msg, name)}


def _decode_or_refuse(cls: type, payload: bytes) -> None:
    try:
        cdr.decode(cls, payload)
    except cdr.ProtocolError:
        pass  # refused with a reason: what the bridge counts as rejected_malformed


@pytest.mark.parametrize("name", sorted(TYPES))
@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
@given(data=st.data())
def test_mutated_vectors_decode_or_are_refused(name: str, data: st.DataObject) -> None:
    base = bytearray(data.draw(st.sampled_from(VECTORS[name])))
    kind = data.draw(st.sampled_from(["cut", "flip", "extend", "splice"]))
    if kind == "cut":
        base = base[: data.draw(st.integers(0, len(base)))]
    elif kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, len(base) - 1))
            base[i] ^= 1 << data.draw(st.integers(0, 7))
    elif kind == "extend":
        base += data.draw(st.binary(min_size=1, max_size=64))
    else:
        i = data.draw(st.integers(0, len(base)))
        base[i:i] = data.draw(st.binary(min_size=1, max_size=16))
    _decode_or_refuse(TYPES[name], bytes(base))


@pytest.mark.parametrize("name", sorted(TYPES))
@settings(max_examples=100, deadline=None, database=None)
@given(payload=st.binary(max_size=256))
def test_random_bytes_decode_or_are_refused(name: str, payload: bytes) -> None:
    _decode_or_refuse(TYPES[name], payload)


def test_every_message_type_has_vectors_to_mutate() -> None:
    assert len(TYPES) >= 10, sorted(TYPES)
