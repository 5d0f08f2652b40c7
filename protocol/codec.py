"""The control plane's codec: each message has two forms, and `decode` reads either.

The binary form (`encode_binary`), a fixed header, the scalar fields as JSON, the arrays as raw
bytes:

    magic "CS" | format u8 (1) | kind u8 | schema u8 | reserved u8 | json length u32 | json | arrays

The JSON holds {"s": scalar fields, "a": [[name, shape], ...]}; each array follows in that
order as little-endian bytes of the dtype its field declares.

The JSON form (`encode_json`), one JSON object that any tool reads and a sensor written in
another language writes:

    {"message": "<Name>", "version": <schema>, <scalar fields>, <array fields as nested lists>,
     "shapes": {<array field>: [dims], ...}}

It opens with '{', never with "CS", so the first byte tells the forms apart. An array is
nested lists of its declared rank; "shapes" (written when the message has arrays, optional to
a writer) gives the shape the nesting cannot (a rank-2 array with no rows). A float is written
in its shortest form that reads back to the same double, so both forms carry every field bit
for bit. `encode` picks the form a message travels in: the JSON form for what is published
(PUBLISHED), the binary one for query replies (large arrays: maps, histories), which a query
gets as JSON by asking for it (`protocol.bus`).

`decode` never trusts the sender: every length is checked against the bytes present and the
hard limits before anything is read, and a message that fails is raised as `Rejected` with the
reason it is counted under. (The hot path's messages use format 2, `protocol.wire`.)
"""

from __future__ import annotations

import json
import math
import struct
from itertools import chain
from typing import Any, NoReturn, TypeVar

import numpy as np
from pydantic import ValidationError

from coopsense.protocol.checks import Rejected
from coopsense.protocol.messages import (
    ALL_MESSAGES,
    Arr,
    Fault,
    FaultAck,
    Message,
    Recorded,
    Stop,
    WorldState,
)
from coopsense.protocol.wire import DEFAULT_LIMITS, MAGIC, Limits, check_opening

FORMAT = 1
_HEAD = struct.Struct("<2sBBBBI")

M = TypeVar("M", bound=Message)
_BY_KIND: dict[int, type[Message]] = {m.KIND: m for m in ALL_MESSAGES}
_BY_NAME: dict[str, type[Message]] = {m.__name__: m for m in ALL_MESSAGES}
_JSON_OPENING = b"{"
# the JSON form's own members: no message has a field of these names
_DOC_MEMBERS = frozenset({"message", "version", "shapes"})
assert all(_DOC_MEMBERS.isdisjoint(m.model_fields) for m in ALL_MESSAGES)

# What is put on the bus travels as JSON: a generic tool (zenoh's z_sub) shows it, and a sensor
# in another language reads and writes it with the JSON it has. Query replies go binary to our
# parts (protocol.bus.BINARY_REPLIES). The fusion centre's readings, every sensor's every tick,
# stay binary too: as JSON they doubled (20.6 -> 38.7 kB a tick) and cost the world 1.6 ms a
# tick, 3-6% of a lockstep mission's ticks per second; a tool reads them with the codec.
PUBLISHED: frozenset[type[Message]] = frozenset({WorldState, Stop, Fault, FaultAck, Recorded})


def encode(msg: Message) -> bytes:
    """The bytes `msg` travels as: its JSON form if its kind is PUBLISHED, else its binary
    form. `decode` reads either."""
    return encode_json(msg) if type(msg) in PUBLISHED else encode_binary(msg)


def encode_json(msg: Message) -> bytes:
    """The JSON form of a message (see the module docstring), opening with its name and
    version: `{"message":"<Name>","version":<n>,`."""
    cls = type(msg)
    doc: dict[str, Any] = {"message": cls.__name__, "version": cls.VERSION}
    doc |= msg.model_dump(mode="json", exclude=set(cls.ARRAYS))
    arrays = {name: np.asarray(getattr(msg, name)) for name in cls.ARRAYS}
    doc |= {name: a.tolist() for name, a in arrays.items()}
    if arrays:
        doc["shapes"] = {name: list(a.shape) for name, a in arrays.items()}
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def encode_binary(msg: Message) -> bytes:
    """The binary form of a message (see the module docstring for the layout)."""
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
    """The kind byte of a binary form, or None if it is too short to have one (or is not one)."""
    return data[3] if len(data) >= _HEAD.size and data[:2] == MAGIC else None


def is_json_form(data: bytes) -> bool:
    """Whether `data` is in the JSON form (it opens with '{'), which `decode` reads as such."""
    return data[:1] == _JSON_OPENING


def decode(
    data: bytes, expect: type[M] | tuple[type[M], ...], limits: Limits = DEFAULT_LIMITS
) -> M:
    """Decode and validate a message of one of the expected types, in either form; raise
    Rejected otherwise."""
    if len(data) > limits.max_bytes:
        raise Rejected("oversized", f"{len(data)} bytes")
    allowed = expect if isinstance(expect, tuple) else (expect,)
    if is_json_form(data):
        return _decode_json(data, allowed, limits)
    if len(data) < _HEAD.size:
        raise Rejected("truncated", "shorter than the header")
    magic, fmt, kind, schema, reserved, hlen = _HEAD.unpack_from(data)
    check_opening(magic, fmt, FORMAT)
    cls = _expected(_BY_KIND.get(kind), str(kind), schema, allowed)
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
    return _validated(cls, fields, allowed)


def _expected(
    cls: type[Message] | None, named: str, schema: object, allowed: tuple[type[M], ...]
) -> type[M]:
    """The message class a form names, if it is one of `allowed` at its schema version."""
    if cls is None:
        raise Rejected("unknown-kind", named[:80])
    if cls not in allowed:
        raise Rejected("unexpected-kind", cls.__name__)
    if schema != cls.VERSION or type(schema) is not int:
        raise Rejected("wrong-version", f"{cls.__name__} schema {schema}, expected {cls.VERSION}")
    return cls


def _validated(cls: type[Message], fields: dict[str, Any], allowed: tuple[type[M], ...]) -> M:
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


def _decode_json(data: bytes, allowed: tuple[type[M], ...], limits: Limits) -> M:
    doc = _parse_json(data, "message")
    if not isinstance(doc, dict):
        raise Rejected("malformed", "the message is not a JSON object")
    name = doc.pop("message", None)
    if not isinstance(name, str):
        raise Rejected("malformed", "no message name")
    cls = _expected(_BY_NAME.get(name), name, doc.pop("version", None), allowed)
    shapes = doc.pop("shapes", {})
    if not isinstance(shapes, dict) or not shapes.keys() <= cls.ARRAYS.keys():
        raise Rejected("malformed", "shapes do not name the message's arrays")
    for field, spec in cls.ARRAYS.items():
        if field in doc:
            doc[field] = _json_array(field, doc[field], spec, shapes.get(field), limits)
    return _validated(cls, doc, allowed)


# the JSON types an array of floats, of ints, takes (bool is not int here: `type(x) is int`)
_FLOAT_TYPES = frozenset({int, float})
_INT_TYPES = frozenset({int})


def _is_count(value: object, limits: Limits) -> bool:
    return type(value) is int and 0 <= value <= limits.max_rows


def _json_array(
    name: str, value: object, spec: Arr, shape: object, limits: Limits
) -> np.ndarray[Any, Any]:
    """The array a JSON field holds: nested lists of the field's rank, of numbers its dtype
    holds exactly (ints for an integer array; a bool or a string is never a number here)."""
    rows = [value] if spec.ndim == 1 else value
    if not isinstance(rows, list) or not all(type(row) is list for row in rows):
        raise Rejected("malformed", f"array {name} is not nested lists of rank {spec.ndim}")
    width = len(rows[0]) if rows else 0
    if any(len(row) != width for row in rows):
        raise Rejected("malformed", f"array {name} is ragged")
    if len(rows) * width > limits.max_rows:
        raise Rejected("oversized", f"array {name}")
    flat = list(chain.from_iterable(rows))
    if not {*map(type, flat)} <= (_FLOAT_TYPES if spec.floating else _INT_TYPES):
        raise Rejected("malformed", f"array {name} holds a value that is not a {spec.dtype}")
    seen = (width,) if spec.ndim == 1 else (len(rows), width)
    if shape is not None and shape != list(seen):
        # only a rank-2 array with no rows needs its shape said: [] cannot say its width
        said: list[Any] = shape if isinstance(shape, list) and len(shape) == 2 else [None, None]
        if spec.ndim != 2 or rows or said[0] != 0 or not _is_count(said[1], limits):
            raise Rejected("malformed", f"shape of array {name} does not fit its values")
        seen = (0, said[1])
    try:
        return np.array(flat, dtype=spec.np_dtype).reshape(seen)
    except OverflowError:
        raise Rejected("invalid", f"array {name} holds a value out of {spec.dtype}") from None


def as_json(data: bytes) -> bytes:
    """A control-plane message, in either form, in its JSON form (`encode_json`): for a tool
    that knows no more than JSON. Raises Rejected if `data` is not a valid control-plane
    message."""
    return encode_json(decode(data, ALL_MESSAGES))


def _no_constant(name: str) -> NoReturn:
    """json.loads reads NaN, Infinity and -Infinity, which JSON has not: refuse them."""
    raise Rejected("non-finite", f"header holds {name}")


def _finite_float(text: str) -> float:
    """A JSON number with a fraction or an exponent, refused if it overflows to infinity."""
    value = float(text)
    if not math.isfinite(value):  # a number with 309 digits or more, or 1e400
        raise Rejected("non-finite", f"header holds {text[:20]}, which overflows a float")
    return value


def _parse_json(raw: bytes, what: str) -> Any:
    """The JSON value of `raw`, refusing NaN, infinities and numbers that overflow a float."""
    try:
        # json.loads(bytes) would sniff the encoding first; a text that opens with '{"' can
        # only be UTF-8 to it, so decode it as json.loads would and skip the sniffing
        text = raw.decode("utf-8", "surrogatepass") if raw[:2] == b'{"' else raw
        return json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise Rejected("malformed", f"{what} is not JSON") from None
    except RecursionError:  # the C scanner's own guard, on arrays or objects nested too deep
        raise Rejected("malformed", f"{what} is nested too deep") from None
    except Rejected:  # a number the hooks refuse
        raise
    except ValueError:  # an integer of more digits than int() converts (sys.int_info)
        raise Rejected("malformed", f"{what} holds an integer too long") from None


def _parse_header(
    raw: bytes, cls: type[Message], limits: Limits
) -> tuple[dict[str, Any], list[tuple[int, ...]]]:
    head = _parse_json(raw, "header")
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
