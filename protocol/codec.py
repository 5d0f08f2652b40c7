"""The binary codec: a fixed header, the scalar fields as JSON, the arrays as raw bytes.

    magic "CS" | format u8 | kind u8 | schema u8 | reserved u8 | json length u32 | json | arrays

The JSON holds {"s": scalar fields, "a": [[name, shape], ...]}; each array follows in that
order as little-endian bytes of the dtype its field declares. `decode` never trusts the sender:
every length is checked against the bytes present and the hard limits before anything is read,
and a message that fails is raised as `Rejected` with the reason it is counted under.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from pydantic import ValidationError

from protocol.messages import ALL_MESSAGES, Message, Rejected

MAGIC = b"CS"
FORMAT = 1
_HEAD = struct.Struct("<2sBBBBI")

M = TypeVar("M", bound=Message)
_BY_KIND: dict[int, type[Message]] = {m.KIND: m for m in ALL_MESSAGES}


@dataclass(frozen=True)
class Limits:
    """Hard limits on what a decoder accepts."""

    max_frame_bytes: int = 16 * 1024 * 1024
    max_header_bytes: int = 64 * 1024
    max_array_items: int = 4 * 1024 * 1024


DEFAULT_LIMITS = Limits()


def encode(msg: Message) -> bytes:
    """Bytes of a message (see the module docstring for the layout)."""
    scalars = msg.model_dump(mode="json", exclude=set(msg.ARRAYS))
    arrays = [(name, getattr(msg, name)) for name in msg.ARRAYS]
    header = json.dumps(
        {"s": scalars, "a": [[name, list(a.shape)] for name, a in arrays]},
        separators=(",", ":"),
        allow_nan=False,
    ).encode()
    parts = [_HEAD.pack(MAGIC, FORMAT, msg.KIND, msg.VERSION, 0, len(header)), header]
    parts += [np.ascontiguousarray(a, dtype=msg.ARRAYS[name].dtype).tobytes() for name, a in arrays]
    return b"".join(parts)


def peek_kind(data: bytes) -> int | None:
    """The kind byte of a frame, or None if it is too short to have one."""
    return data[3] if len(data) >= _HEAD.size and data[:2] == MAGIC else None


def decode(
    data: bytes, expect: type[M] | tuple[type[M], ...], limits: Limits = DEFAULT_LIMITS
) -> M:
    """Decode and validate a message of one of the expected types; raise Rejected otherwise."""
    if len(data) > limits.max_frame_bytes:
        raise Rejected("oversized", f"{len(data)} bytes")
    if len(data) < _HEAD.size:
        raise Rejected("truncated", "shorter than the header")
    magic, fmt, kind, schema, _, hlen = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise Rejected("bad-magic")
    if fmt != FORMAT:
        raise Rejected("wrong-version", f"format {fmt}, expected {FORMAT}")
    cls = _BY_KIND.get(kind)
    if cls is None:
        raise Rejected("unknown-kind", str(kind))
    allowed = expect if isinstance(expect, tuple) else (expect,)
    if cls not in allowed:
        raise Rejected("unexpected-kind", cls.__name__)
    if schema != cls.VERSION:
        raise Rejected("wrong-version", f"{cls.__name__} schema {schema}, expected {cls.VERSION}")
    if hlen > limits.max_header_bytes or _HEAD.size + hlen > len(data):
        raise Rejected("truncated" if hlen <= limits.max_header_bytes else "oversized", "header")
    fields = _parse_header(data[_HEAD.size : _HEAD.size + hlen], cls, limits)
    offset = _HEAD.size + hlen
    for name, shape in fields.pop("__arrays__"):
        dtype = np.dtype(cls.ARRAYS[name].dtype)
        nbytes = math.prod(shape) * dtype.itemsize
        if offset + nbytes > len(data):
            raise Rejected("truncated", f"array {name}")
        fields[name] = np.frombuffer(
            data, dtype=dtype, count=math.prod(shape), offset=offset
        ).reshape(shape)
        offset += nbytes
    if offset != len(data):
        raise Rejected("malformed", "trailing bytes")
    try:
        msg = cls.model_validate(fields)
    except ValidationError as err:
        first = err.errors()[0]
        reason = "non-finite" if "NaN" in first["msg"] else "invalid"
        raise Rejected(reason, f"{'.'.join(map(str, first['loc']))}: {first['msg']}") from None
    assert isinstance(msg, allowed)
    return msg


def _parse_header(raw: bytes, cls: type[Message], limits: Limits) -> dict[str, Any]:
    try:
        head = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise Rejected("malformed", "header is not JSON") from None
    if not isinstance(head, dict) or not isinstance(head.get("s"), dict):
        raise Rejected("malformed", "header has no scalar section")
    arrays = head.get("a")
    if not isinstance(arrays, list) or len(arrays) != len(cls.ARRAYS):
        raise Rejected("malformed", "array list does not match the message")
    parsed: list[tuple[str, tuple[int, ...]]] = []
    for entry, (name, spec) in zip(arrays, cls.ARRAYS.items(), strict=True):
        ok = (
            isinstance(entry, list)
            and len(entry) == 2
            and entry[0] == name
            and isinstance(entry[1], list)
            and len(entry[1]) == spec.ndim
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in entry[1])
        )
        if not ok:
            raise Rejected("malformed", f"bad descriptor for array {name}")
        shape = tuple(entry[1])
        if math.prod(shape) > limits.max_array_items:
            raise Rejected("oversized", f"array {name}")
        parsed.append((name, shape))
    fields: dict[str, Any] = dict(head["s"])
    if set(fields) & set(cls.ARRAYS):
        raise Rejected("malformed", "array sent as a scalar")
    fields["__arrays__"] = parsed
    return fields
