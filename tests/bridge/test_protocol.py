"""The wire protocol: schemas, test vectors, and byte compatibility with ROS 2's CDR.

rosbags (an independent, pure-Python ROS 2 serializer) reads the same .msg files: the bytes it
produces must equal ours, which is what a lab's ROS 2 node would put on the wire.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from octscan.bridge import cdr, generate, keys, messages
from octscan.bridge.jsonview import from_json, to_json
from octscan.bridge.msgdef import MsgDefError, parse_msg

NOT_MESSAGES = ("invalid.json", "commands.json")
VECTORS = sorted(p for p in generate.VECTORS_DIR.glob("*.json") if p.name not in NOT_MESSAGES)


@pytest.fixture(scope="module")
def ros_typestore():  # type: ignore[no-untyped-def]
    store = get_typestore(Stores.EMPTY)
    types = {}
    for path in sorted(generate.MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"octscan_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def _vector_cases() -> list[tuple[str, dict, str]]:
    cases = []
    for path in VECTORS:
        doc = json.loads(path.read_text())
        for v in doc["vectors"]:
            cases.append((doc["message"].rsplit("/", 1)[1], v["fields"], v["cdr_hex"]))
    return cases


def test_generated_files_are_up_to_date() -> None:
    stale = generate.stale_files()
    assert not stale, f"run python -m octscan.bridge.generate: {stale}"


def test_every_message_has_a_vector_and_a_schema() -> None:
    msg_files = {p.stem for p in generate.MSG_DIR.glob("*.msg")}
    assert msg_files == set(messages.MESSAGE_TYPES)
    assert {p.stem for p in VECTORS} == msg_files


@pytest.mark.parametrize(("name", "fields", "cdr_hex"), _vector_cases())
def test_vectors_decode_and_encode_both_ways(name: str, fields: dict, cdr_hex: str) -> None:
    cls = messages.MESSAGE_TYPES[name]
    decoded = cdr.decode(cls, bytes.fromhex(cdr_hex))
    assert to_json(decoded) == fields
    assert cdr.encode(from_json(cls, fields)).hex() == cdr_hex


@pytest.mark.parametrize(("name", "fields", "cdr_hex"), _vector_cases())
def test_vectors_match_ros2_cdr(ros_typestore, name: str, fields: dict, cdr_hex: str) -> None:  # type: ignore[no-untyped-def]
    typename = f"octscan_msgs/msg/{name}"
    ros_msg = ros_typestore.deserialize_cdr(bytes.fromhex(cdr_hex), typename)
    assert bytes(ros_typestore.serialize_cdr(ros_msg, typename)).hex() == cdr_hex
    # Field by field, rosbags reads what we wrote.
    ours = cdr.decode(messages.MESSAGE_TYPES[name], bytes.fromhex(cdr_hex))
    for key, value in to_json(ours).items():
        theirs = getattr(ros_msg, key)
        if isinstance(value, dict):
            assert value == {k: getattr(theirs, k) for k in value}
        elif isinstance(value, str) and isinstance(theirs, np.ndarray):
            assert bytes(theirs).hex() == value
        elif isinstance(value, list) and value and isinstance(value[0], float):
            assert np.array_equal(np.asarray(theirs), np.asarray(value))
        else:
            assert (list(theirs) if isinstance(value, list) else theirs) == value


@pytest.mark.parametrize(
    "case", json.loads((generate.VECTORS_DIR / "invalid.json").read_text())["vectors"]
)
def test_invalid_vectors_are_rejected(case: dict) -> None:
    cls = messages.MESSAGE_TYPES[case["message"].rsplit("/", 1)[1]]
    with pytest.raises(cdr.ProtocolError):
        cdr.decode(cls, bytes.fromhex(case["cdr_hex"]))


def test_random_garbage_never_escapes_as_another_exception() -> None:
    rng = np.random.default_rng(0)
    good = cdr.encode(generate.example_messages()["BridgeStatus"][0])
    for _ in range(2000):
        data = bytearray(good)
        for i in rng.integers(0, len(data), size=int(rng.integers(1, 6))):
            data[i] = int(rng.integers(0, 256))
        data = data[: int(rng.integers(0, len(data) + 1))]
        try:
            cdr.decode(messages.BridgeStatus, bytes(data))
        except cdr.ProtocolError:
            pass


def test_wrong_array_length_is_refused_on_encode() -> None:
    with pytest.raises(cdr.ProtocolError, match="position: expected 5 values, got 4"):
        cdr.encode(messages.JointCommand(position=np.zeros(4)))


def test_large_image_round_trips() -> None:
    data = np.random.default_rng(1).integers(0, 256, 640 * 480 * 3, dtype=np.uint8).tobytes()
    frame = messages.EndoscopeFrame(encoding="bgr8", width_px=640, height_px=480, data=data)
    assert cdr.decode(messages.EndoscopeFrame, cdr.encode(frame)).data == data


def test_keys_are_versioned_and_ros_topic_names() -> None:
    for stream in keys.STREAMS:
        k = keys.key("twin", stream.suffix)
        assert k.startswith("octscan/v1/twin/")
        assert keys.version_of_key(k) == 1
        assert all(seg[0].isalpha() and seg.replace("_", "").isalnum() for seg in k.split("/"))
    with pytest.raises(ValueError, match="robot id"):
        keys.key("Twin-1", "status")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("float64 x 3.0", "default values"),
        ("float64[0] x", "length must be > 0"),
        ("std_msgs/Header h", "only octscan_msgs"),
        ("uint8 lower=1", "UPPER_CASE"),
        ("float64 BadName", "lower_snake_case"),
    ],
)
def test_msg_parser_refuses_what_it_does_not_support(text: str, problem: str) -> None:
    with pytest.raises(MsgDefError, match=problem):
        parse_msg("X", text)


def test_protocol_doc_names_every_message_and_key() -> None:
    doc = (Path(generate.SHARED) / "PROTOCOL.md").read_text()
    for name in messages.MESSAGE_TYPES:
        assert f"`{name}`" in doc, name
    for stream in keys.STREAMS:
        assert f"`{stream.suffix}`" in doc, stream.suffix


def test_a_newer_minor_version_with_appended_fields_is_read() -> None:
    cmd = messages.JointCommand(position=np.arange(5.0))
    cmd.header.protocol_minor = messages.PROTOCOL_MINOR + 1
    payload = cdr.encode(cmd) + bytes(range(16))  # fields a later minor version appended
    assert np.array_equal(cdr.decode(messages.JointCommand, payload).position, np.arange(5.0))
    cmd.header.protocol_minor = messages.PROTOCOL_MINOR
    with pytest.raises(cdr.ProtocolError, match="unexpected bytes"):
        cdr.decode(messages.JointCommand, cdr.encode(cmd) + bytes(range(16)))
