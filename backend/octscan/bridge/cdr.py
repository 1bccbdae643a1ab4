"""CDR encoding of the protocol's messages, byte-compatible with ROS 2 (shared/PROTOCOL.md).

A payload is the 4-byte encapsulation header ``00 01 00 00`` (plain CDR, little-endian) followed
by the message's fields in ``.msg`` order, each primitive aligned to its own size (at most 8)
counted from the end of the encapsulation header; strings are a uint32 length that counts a
terminating NUL, then the UTF-8 bytes and the NUL; sequences are a uint32 count then the elements;
fixed arrays are the elements alone. This is what rmw_zenoh and zenoh-plugin-ros2dds carry for a
ROS 2 topic of the same type, so a lab's ROS 2 node can publish octscan messages directly.

:func:`encode` and :func:`decode` are compiled once per message type from the schemas embedded in
:mod:`octscan.bridge._msgdefs` (generated from shared/octscan_msgs/msg; a test checks they match).
Decoding never trusts a length: anything short, overlong, badly terminated or out of range
raises :class:`ProtocolError` naming the field.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from octscan.bridge import messages
from octscan.bridge._msgdefs import MSG_DEFINITIONS
from octscan.bridge.msgdef import PRIMITIVE_FORMATS, FieldDef, MsgDef, parse_msg
from octscan.errors import OctscanError

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_ALLOWED_TRAILING = 3
"""Zero padding some writers append to reach a multiple of 4 bytes."""


class ProtocolError(OctscanError):
    """A payload that is not a valid encoding of the expected message."""


_Encoder = Callable[[bytearray, Any], None]
_Decoder = Callable[[memoryview, int], tuple[Any, int]]
T = TypeVar("T")


def _pad(buf: bytearray, align: int) -> None:
    rem = (len(buf) - 4) % align
    if rem:
        buf.extend(b"\x00" * (align - rem))


def _aligned(pos: int, align: int) -> int:
    rem = (pos - 4) % align
    return pos + (align - rem if rem else 0)


def _need(view: memoryview, pos: int, size: int, name: str) -> None:
    if pos + size > len(view):
        raise ProtocolError(f"{name}: payload ends {pos + size - len(view)} bytes too early")


def _primitive_codec(fd: FieldDef) -> tuple[_Encoder, _Decoder]:
    fmt = PRIMITIVE_FORMATS[fd.base]
    size = struct.calcsize(fmt)
    packer = struct.Struct("<" + fmt)
    name = fd.name
    is_bool = fd.base == "bool"
    is_float = fd.base.startswith("float")

    def enc(buf: bytearray, value: Any) -> None:
        _pad(buf, size)
        try:
            buf.extend(packer.pack(bool(value) if is_bool else (value if is_float else int(value))))
        except (struct.error, TypeError, ValueError) as exc:
            raise ProtocolError(f"{name}: {value!r} is not a {fd.base}") from exc

    def dec(view: memoryview, pos: int) -> tuple[Any, int]:
        pos = _aligned(pos, size)
        _need(view, pos, size, name)
        if is_bool and view[pos] > 1:
            raise ProtocolError(f"{name}: bool byte is {view[pos]}, not 0 or 1")
        return packer.unpack_from(view, pos)[0], pos + size

    return enc, dec


def _string_codec(name: str) -> tuple[_Encoder, _Decoder]:
    def enc(buf: bytearray, value: Any) -> None:
        if not isinstance(value, str):
            raise ProtocolError(f"{name}: expected a string, got {type(value).__name__}")
        raw = value.encode("utf-8")
        if b"\x00" in raw:
            raise ProtocolError(f"{name}: strings may not contain NUL")
        _pad(buf, 4)
        buf.extend(struct.pack("<I", len(raw) + 1))
        buf.extend(raw)
        buf.append(0)

    def dec(view: memoryview, pos: int) -> tuple[Any, int]:
        pos = _aligned(pos, 4)
        _need(view, pos, 4, name)
        (length,) = struct.unpack_from("<I", view, pos)
        pos += 4
        if length == 0:
            return "", pos
        _need(view, pos, length, name)
        raw = bytes(view[pos : pos + length])
        if raw[-1] != 0:
            raise ProtocolError(f"{name}: string is not NUL-terminated")
        if 0 in raw[:-1]:
            raise ProtocolError(f"{name}: string contains a NUL before its end")
        try:
            text = raw[:-1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError(f"{name}: string is not UTF-8") from exc
        return text, pos + length

    return enc, dec


def _count_codec(fd: FieldDef) -> tuple[Callable[[bytearray, int], None], Callable[..., Any]]:
    """Writes/reads the element count of an array field and checks it against the schema."""
    name = fd.name

    def write(buf: bytearray, n: int) -> None:
        if fd.kind == "array":
            if n != fd.length:
                raise ProtocolError(f"{name}: expected {fd.length} values, got {n}")
            return
        if fd.kind == "bounded" and n > fd.length:
            raise ProtocolError(f"{name}: at most {fd.length} values, got {n}")
        _pad(buf, 4)
        buf.extend(struct.pack("<I", n))

    def read(view: memoryview, pos: int, min_size: int) -> tuple[int, int]:
        if fd.kind == "array":
            return fd.length, pos
        pos = _aligned(pos, 4)
        _need(view, pos, 4, name)
        (n,) = struct.unpack_from("<I", view, pos)
        pos += 4
        if fd.kind == "bounded" and n > fd.length:
            raise ProtocolError(f"{name}: {n} values, more than the bound {fd.length}")
        if n * min_size > len(view) - pos:
            raise ProtocolError(f"{name}: claims {n} elements, more than the payload holds")
        return n, pos

    return write, read


def _array_codec(fd: FieldDef, element: tuple[_Encoder, _Decoder]) -> tuple[_Encoder, _Decoder]:
    name = fd.name
    write_count, read_count = _count_codec(fd)
    if fd.base in ("uint8", "byte", "char"):

        def enc_bytes(buf: bytearray, value: Any) -> None:
            raw = bytes(value) if not isinstance(value, np.ndarray) else value.tobytes()
            write_count(buf, len(raw))
            buf.extend(raw)

        def dec_bytes(view: memoryview, pos: int) -> tuple[Any, int]:
            n, pos = read_count(view, pos, 1)
            _need(view, pos, n, name)
            return bytes(view[pos : pos + n]), pos + n

        return enc_bytes, dec_bytes
    if fd.is_primitive and fd.base != "bool":
        fmt = PRIMITIVE_FORMATS[fd.base]
        dtype = np.dtype("<" + fmt)
        size = dtype.itemsize
        out_dtype = np.float64 if fd.base.startswith("float") else dtype.newbyteorder("=")

        def enc_num(buf: bytearray, value: Any) -> None:
            try:
                arr = np.asarray(value, dtype=dtype).ravel()
            except (TypeError, ValueError) as exc:
                raise ProtocolError(f"{name}: not an array of {fd.base}") from exc
            write_count(buf, arr.size)
            if arr.size:
                _pad(buf, size)
                buf.extend(arr.tobytes())

        def dec_num(view: memoryview, pos: int) -> tuple[Any, int]:
            n, pos = read_count(view, pos, size)
            if n:
                pos = _aligned(pos, size)
                _need(view, pos, n * size, name)
            out = np.frombuffer(view, dtype=dtype, count=n, offset=pos)
            return out.astype(out_dtype), pos + n * size

        return enc_num, dec_num
    enc_el, dec_el = element

    def enc_list(buf: bytearray, value: Any) -> None:
        items = list(value)
        write_count(buf, len(items))
        for item in items:
            enc_el(buf, item)

    def dec_list(view: memoryview, pos: int) -> tuple[Any, int]:
        n, pos = read_count(view, pos, 1)
        out = []
        for _ in range(n):
            item, pos = dec_el(view, pos)
            out.append(item)
        return tuple(out), pos

    return enc_list, dec_list


class _Compiled:
    def __init__(self, msgdef: MsgDef, cls: type, codecs: list[tuple[_Encoder, _Decoder]]):
        self.msgdef = msgdef
        self.cls = cls
        self.names = [f.name for f in msgdef.fields]
        self.codecs = codecs

    def encode_into(self, buf: bytearray, msg: Any) -> None:
        for name, (enc, _) in zip(self.names, self.codecs, strict=True):
            enc(buf, getattr(msg, name))

    def decode_from(self, view: memoryview, pos: int) -> tuple[Any, int]:
        values = {}
        for name, (_, dec) in zip(self.names, self.codecs, strict=True):
            values[name], pos = dec(view, pos)
        return self.cls(**values), pos


def _compile_all() -> dict[str, _Compiled]:
    defs = {name: parse_msg(name, text) for name, text in MSG_DEFINITIONS.items()}
    compiled: dict[str, _Compiled] = {}

    def build(name: str) -> _Compiled:
        if name in compiled:
            return compiled[name]
        msgdef = defs[name]
        cls = messages.MESSAGE_TYPES.get(name)
        if cls is None:
            raise ProtocolError(f"{name}.msg has no dataclass in octscan.bridge.messages")
        py_fields = [f.name for f in dataclasses.fields(cls)]
        msg_fields = [f.name for f in msgdef.fields]
        if py_fields != msg_fields:
            raise ProtocolError(f"{name}: dataclass fields {py_fields} != .msg fields {msg_fields}")
        for const in msgdef.constants:
            if getattr(cls, const.name, None) != const.value:
                raise ProtocolError(f"{name}.{const.name}: dataclass and .msg disagree")
        codecs = []
        for fd in msgdef.fields:
            if fd.is_primitive:
                element = _primitive_codec(fd)
            elif fd.base == "string":
                element = _string_codec(fd.name)
            elif fd.base in defs:
                sub = build(fd.base)
                element = (sub.encode_into, sub.decode_from)
            else:
                raise ProtocolError(f"{name}.{fd.name}: unknown type {fd.base}")
            codecs.append(element if fd.kind == "scalar" else _array_codec(fd, element))
        compiled[name] = _Compiled(msgdef, cls, codecs)
        return compiled[name]

    for name in defs:
        build(name)
    missing = set(messages.MESSAGE_TYPES) - set(defs)
    if missing:
        raise ProtocolError(f"dataclasses without a .msg: {sorted(missing)}")
    return compiled


_COMPILED = _compile_all()


def schema(msg_name: str) -> MsgDef:
    """The parsed ``.msg`` schema of a message."""
    return _COMPILED[msg_name].msgdef


def encode(msg: messages.Message) -> bytes:
    """CDR payload of a message (encapsulation header included)."""
    compiled = _COMPILED.get(type(msg).MSG)
    if compiled is None or not isinstance(msg, compiled.cls):
        raise ProtocolError(f"{type(msg).__name__} is not a protocol message")
    buf = bytearray(ENCAPSULATION_CDR_LE)
    compiled.encode_into(buf, msg)
    return bytes(buf)


def decode(cls: type[T], payload: bytes | bytearray | memoryview) -> T:
    """Decode a CDR payload as message ``cls``; raises ProtocolError if it is not one."""
    compiled = _COMPILED[cls.MSG]  # type: ignore[attr-defined]
    view = memoryview(payload).cast("B")
    if len(view) < 4:
        raise ProtocolError("payload shorter than the 4-byte CDR encapsulation header")
    if bytes(view[:2]) != ENCAPSULATION_CDR_LE[:2]:
        raise ProtocolError(
            f"encapsulation {bytes(view[:2]).hex()} is not plain little-endian CDR (0001)"
        )
    msg, end = compiled.decode_from(view, 4)
    trailing = view[end:]
    header = getattr(msg, "header", None)
    if (
        header is not None
        and header.protocol_version == messages.PROTOCOL_VERSION
        and header.protocol_minor > messages.PROTOCOL_MINOR
    ):
        # A newer minor version appends fields at the end: read what this version knows.
        return msg
    if len(trailing) > _ALLOWED_TRAILING or any(trailing):
        raise ProtocolError(f"{len(trailing)} unexpected bytes after the {compiled.msgdef.name}")
    return msg
