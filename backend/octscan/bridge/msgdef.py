"""Parse ROS 2 ``.msg`` definitions (the subset the protocol uses) into field lists.

The message schemas of the wire protocol are the ``.msg`` files of ``shared/octscan_msgs/msg``
(shared/PROTOCOL.md). A line is a constant (``uint8 NAME=1``), a field (``float64[5] position``),
a comment or blank. Field types are the ROS 2 primitives, ``string``, or another message of the
package; arrays are fixed (``T[N]``), unbounded (``T[]``) or bounded (``T[<=N]``) sequences.
Default values and bounded strings are not used by the protocol and are refused.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PRIMITIVE_FORMATS = {
    "bool": "?",
    "byte": "B",
    "char": "B",
    "int8": "b",
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
    "float32": "f",
    "float64": "d",
}
"""struct format of each ROS 2 primitive (little-endian is applied by the codec)."""

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_CONST = re.compile(r"^[A-Z][A-Z0-9_]*$")
_TYPE = re.compile(r"^(?P<base>[A-Za-z][A-Za-z0-9_/]*)(?:\[(?P<bound><=)?(?P<n>\d*)\])?$")


class MsgDefError(ValueError):
    """A ``.msg`` definition outside the supported subset."""


@dataclass(frozen=True)
class FieldDef:
    """One field: ``base`` is a primitive, ``string`` or a message name of the package."""

    name: str
    base: str
    kind: str
    """"scalar", "array" (fixed length), "sequence" (unbounded) or "bounded" (at most length)."""
    length: int = 0

    @property
    def is_primitive(self) -> bool:
        return self.base in PRIMITIVE_FORMATS


@dataclass(frozen=True)
class ConstantDef:
    name: str
    base: str
    value: int | float | bool


@dataclass(frozen=True)
class MsgDef:
    """A parsed message: its name (``Envelope``), fields in wire order and constants."""

    name: str
    fields: tuple[FieldDef, ...]
    constants: tuple[ConstantDef, ...]


def _strip_comment(line: str) -> str:
    return line.split("#", 1)[0].strip()


def _constant_value(base: str, text: str, where: str) -> int | float | bool:
    try:
        if base == "bool":
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text.lower() in ("true", "1")
        if base.startswith("float"):
            return float(text)
        return int(text, 0)
    except ValueError as exc:
        raise MsgDefError(f"{where}: constant value {text!r} is not a {base}") from exc


def parse_msg(name: str, text: str) -> MsgDef:
    """Parse the text of ``name.msg``; raises MsgDefError naming the line on anything else."""
    fields: list[FieldDef] = []
    constants: list[ConstantDef] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw)
        if not line:
            continue
        where = f"{name}.msg line {number}"
        parts = line.split(None, 1)
        if len(parts) != 2:
            raise MsgDefError(f"{where}: expected '<type> <name>'")
        type_text, rest = parts
        if "=" in rest:
            const_name, _, value = (s.strip() for s in rest.partition("="))
            if not _CONST.match(const_name) or type_text not in PRIMITIVE_FORMATS:
                raise MsgDefError(f"{where}: constants must be UPPER_CASE primitives")
            constants.append(
                ConstantDef(const_name, type_text, _constant_value(type_text, value, where))
            )
            continue
        if len(rest.split()) != 1:
            raise MsgDefError(f"{where}: default values are not supported")
        if not _NAME.match(rest):
            raise MsgDefError(f"{where}: field name {rest!r} must be lower_snake_case")
        match = _TYPE.match(type_text)
        if match is None:
            raise MsgDefError(f"{where}: cannot read the type {type_text!r}")
        base = match["base"]
        if "/" in base:
            package, _, base = base.rpartition("/")
            if package not in ("octscan_msgs", "octscan_msgs/msg"):
                raise MsgDefError(f"{where}: only octscan_msgs types may be nested")
        if match["n"] is None and "[" not in type_text:
            kind, length = "scalar", 0
        elif match["bound"]:
            kind, length = "bounded", int(match["n"] or 0)
        elif match["n"]:
            kind, length = "array", int(match["n"])
        else:
            kind, length = "sequence", 0
        if kind in ("array", "bounded") and length <= 0:
            raise MsgDefError(f"{where}: array length must be > 0")
        fields.append(FieldDef(rest, base, kind, length))
    return MsgDef(name, tuple(fields), tuple(constants))
