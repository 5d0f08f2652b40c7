"""The control plane's codec: a fixed header, the scalar fields as JSON, the arrays as raw bytes.

    magic "CS" | format u8 (1) | kind u8 | schema u8 | reserved u8 | json length u32 | json | arrays

The JSON holds {"s": scalar fields, "a": [[name, shape], ...]}; each array follows in that
order as little-endian bytes of the dtype its field declares. `decode` never trusts the sender:
every length is checked against the bytes present and the hard limits before anything is read,
and a message that fails is raised as `Rejected` with the reason it is counted under. (The hot
path's messages use format 2, `protocol.wire`.)
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any, NoReturn, TypeVar

import numpy as np
from pydantic import ValidationError

from coopsense.protocol.checks import Rejected
from coopsense.protocol.messages import ALL_MESSAGES, Message
from coopsense.protocol.wire import DEFAULT_LIMITS, MAGIC, Limits, check_opening

FORMAT = 1
_HEAD = struct.Struct("<2sBBBBI")

M = TypeVar("M", bound=Message)
_BY_KIND: dict[int, type[Message]] = {m.KIND: m for m in ALL_MESSAGES}


def encode(msg: Message) -> bytes:
    """Bytes of a message (see the module docstring for the layout)."""
    cls = type(msg)
    scalars = msg.model_dump(mode="json", exclude=set(cls.ARRAYS))
    arrays = [
        np.ascontiguousarray(getattr(msg, name), dtype=spec.np_dtype)
        for name, spec in cls.ARRAYS.items()
    ]
    header = json.dumps(
        {
            "s": scalars,
            "a": [[name, list(a.shape)] for name, a in zip(cls.ARRAYS, arrays, strict=True)],
        },
        separators=(",", ":"),
        allow_nan=False,
    ).encode()
    # a C-contiguous array joins as its raw bytes, as tobytes() would give them
    parts: list[Any] = [_HEAD.pack(MAGIC, FORMAT, cls.KIND, cls.VERSION, 0, len(header)), header]
    return b"".join(parts + arrays)


def peek_kind(data: bytes) -> int | None:
    """The kind byte of a frame, or None if it is too short to have one."""
    return data[3] if len(data) >= _HEAD.size and data[:2] == MAGIC else None


def decode(
    data: bytes, expect: type[M] | tuple[type[M], ...], limits: Limits = DEFAULT_LIMITS
) -> M:
    """Decode and validate a message of one of the expected types; raise Rejected otherwise."""
    if len(data) > limits.max_bytes:
        raise Rejected("oversized", f"{len(data)} bytes")
    if len(data) < _HEAD.size:
        raise Rejected("truncated", "shorter than the header")
    magic, fmt, kind, schema, reserved, hlen = _HEAD.unpack_from(data)
    check_opening(magic, fmt, FORMAT)
    cls = _BY_KIND.get(kind)
    if cls is None:
        raise Rejected("unknown-kind", str(kind))
    allowed = expect if isinstance(expect, tuple) else (expect,)
    if cls not in allowed:
        raise Rejected("unexpected-kind", cls.__name__)
    if schema != cls.VERSION:
        raise Rejected("wrong-version", f"{cls.__name__} schema {schema}, expected {cls.VERSION}")
    if reserved:
        raise Rejected("malformed", f"byte 5 is {reserved}, expected 0")
    if hlen > limits.max_header_bytes or _HEAD.size + hlen > len(data):
        raise Rejected("truncated" if hlen <= limits.max_header_bytes else "oversized", "header")
    fields, shapes = _parse_header(data[_HEAD.size : _HEAD.size + hlen], cls, limits)
    offset = _HEAD.size + hlen
    for (name, spec), shape in zip(cls.ARRAYS.items(), shapes, strict=True):
        dtype = spec.np_dtype
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        if offset + nbytes > len(data):
            raise Rejected("truncated", f"array {name}")
        arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        fields[name] = arr.reshape(shape) if len(shape) > 1 else arr
        offset += nbytes
    if offset != len(data):
        raise Rejected("malformed", "trailing bytes")
    try:
        msg = cls.model_validate(fields)
    except ValidationError as err:
        first = err.errors()[0]
        # a float scalar declared finite fails as `finite_number`; a float array as the
        # message validator's "holds a NaN or an infinity"
        nan = first["type"] == "finite_number" or "NaN" in first["msg"]
        reason = "non-finite" if nan else "invalid"
        raise Rejected(reason, f"{'.'.join(map(str, first['loc']))}: {first['msg']}") from None
    assert isinstance(msg, allowed)
    return msg


def as_json(data: bytes) -> bytes:
    """A control-plane message as plain JSON, for a tool that knows no more than JSON: its
    name and version, its scalar fields, and its arrays as nested lists (every float in a
    message is finite, so JSON holds them all). Raises Rejected if `data` is not a valid
    control-plane message."""
    kind = peek_kind(data)
    cls = _BY_KIND.get(kind) if kind is not None else None
    if cls is None:
        raise Rejected("unknown-kind", "not a control-plane message")
    msg = decode(data, cls)
    doc: dict[str, Any] = {"message": cls.__name__, "version": cls.VERSION}
    doc |= msg.model_dump(mode="json", exclude=set(cls.ARRAYS))
    for name in cls.ARRAYS:
        doc[name] = np.asarray(getattr(msg, name)).tolist()
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def _no_constant(name: str) -> NoReturn:
    """json.loads reads NaN, Infinity and -Infinity, which JSON has not: refuse them."""
    raise Rejected("non-finite", f"header holds {name}")


def _finite_float(text: str) -> float:
    """A JSON number with a fraction or an exponent, refused if it overflows to infinity."""
    value = float(text)
    if not math.isfinite(value):  # a number with 309 digits or more, or 1e400
        raise Rejected("non-finite", f"header holds {text[:20]}, which overflows a float")
    return value


def _parse_header(
    raw: bytes, cls: type[Message], limits: Limits
) -> tuple[dict[str, Any], list[tuple[int, ...]]]:
    try:
        # json.loads(bytes) would sniff the encoding first; a header that opens with '{"' can
        # only be UTF-8 to it, so decode it as json.loads would and skip the sniffing
        text = raw.decode("utf-8", "surrogatepass") if raw[:2] == b'{"' else raw
        head = json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise Rejected("malformed", "header is not JSON") from None
    except RecursionError:  # the C scanner's own guard, on arrays or objects nested too deep
        raise Rejected("malformed", "header is nested too deep") from None
    if not isinstance(head, dict) or not isinstance(head.get("s"), dict):
        raise Rejected("malformed", "header has no scalar section")
    arrays = head.get("a")
    if not isinstance(arrays, list) or len(arrays) != len(cls.ARRAYS):
        raise Rejected("malformed", "array list does not match the message")
    shapes: list[tuple[int, ...]] = []
    for entry, (name, spec) in zip(arrays, cls.ARRAYS.items(), strict=True):
        ok = (
            isinstance(entry, list)
            and len(entry) == 2
            and entry[0] == name
            and isinstance(dims := entry[1], list)
            and len(dims) == spec.ndim
        )
        if ok:
            for d in dims:  # JSON gives exact ints and bools: `type(d) is int` excludes bools
                if type(d) is not int or d < 0:
                    ok = False
                    break
        if not ok:
            raise Rejected("malformed", f"bad descriptor for array {name}")
        shape = tuple(dims)
        if math.prod(shape) > limits.max_rows:
            raise Rejected("oversized", f"array {name}")
        shapes.append(shape)
    fields: dict[str, Any] = dict(head["s"])
    if not fields.keys().isdisjoint(cls.ARRAYS):
        raise Rejected("malformed", "array sent as a scalar")
    # a scalar of this name has always been dropped (the decoder once kept the array list
    # under it in this dict); keep it so, so that no verdict changes
    fields.pop("__arrays__", None)
    return fields, shapes
