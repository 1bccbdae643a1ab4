"""Messages as plain JSON values (for test vectors, logs and the console), driven by the schema.

Numbers stay numbers (floats keep every bit through ``repr``), ``uint8[]`` becomes a hex string,
arrays become lists and nested messages objects; ``from_json(to_json(m))`` encodes the same.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np

from octscan.bridge import cdr, messages

T = TypeVar("T")


def to_json(msg: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for fd in cdr.schema(type(msg).MSG).fields:
        value = getattr(msg, fd.name)
        if fd.base in ("uint8", "byte", "char") and fd.kind != "scalar":
            out[fd.name] = bytes(value).hex()
        elif fd.base in messages.MESSAGE_TYPES:
            out[fd.name] = to_json(value) if fd.kind == "scalar" else [to_json(v) for v in value]
        elif fd.kind != "scalar":
            arr = np.asarray(value).ravel() if fd.base != "string" else list(value)
            out[fd.name] = [_scalar(fd.base, v) for v in arr]
        else:
            out[fd.name] = _scalar(fd.base, value)
    return out


def _scalar(base: str, value: Any) -> Any:
    if base == "bool":
        return bool(value)
    if base.startswith("float"):
        return float(value)
    if base == "string":
        return str(value)
    return int(value)


def from_json(cls: type[T], data: dict[str, Any]) -> T:
    msgdef = cdr.schema(cls.MSG)  # type: ignore[attr-defined]
    names = {fd.name for fd in msgdef.fields}
    unknown = set(data) - names
    if unknown:
        raise cdr.ProtocolError(f"{cls.MSG}: unknown fields {sorted(unknown)}")  # type: ignore[attr-defined]
    values: dict[str, Any] = {}
    for fd in msgdef.fields:
        if fd.name not in data:
            continue
        value = data[fd.name]
        if fd.base in ("uint8", "byte", "char") and fd.kind != "scalar":
            values[fd.name] = bytes.fromhex(value)
        elif fd.base in messages.MESSAGE_TYPES:
            sub = messages.MESSAGE_TYPES[fd.base]
            values[fd.name] = (
                from_json(sub, value)
                if fd.kind == "scalar"
                else tuple(from_json(sub, v) for v in value)
            )
        elif fd.kind != "scalar":
            values[fd.name] = (
                tuple(value) if fd.base == "string" else np.asarray(value, dtype=np.float64)
            )
        else:
            values[fd.name] = value
    return cls(**values)
