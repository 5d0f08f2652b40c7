"""Control-plane messages as JSON documents with a JSON Schema, for tools that read JSON
(a recording, `coopsense.broker_sim.recorder`; Foxglove).

A document holds the message's scalar fields as JSON and each numpy field as an `NDArray`
object: its little-endian dtype, its shape and its raw bytes in base64, so that no float is
rounded through a decimal form and a replay gets the very arrays that were sent. `schema_of`
gives the JSON Schema of a message kind (title `coopsense.<Name>`), with the NDArray object
under `$defs`; `from_doc` validates a document back into its message, as `codec.decode` does
bytes.
"""

from __future__ import annotations

import base64
from functools import cache
from typing import Any, TypeVar, get_type_hints

import numpy as np
from pydantic import TypeAdapter

from coopsense.protocol.messages import Message

M = TypeVar("M", bound=Message)

NDARRAY_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "a numpy array: little-endian dtype, shape, raw bytes (C order) in base64",
    "properties": {
        "dtype": {"type": "string"},
        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["dtype", "shape", "data"],
    "additionalProperties": False,
}


def array_doc(values: np.ndarray[Any, Any], dtype: str) -> dict[str, Any]:
    """An array as an NDArray object, in `dtype` (a little-endian numpy dtype string)."""
    raw = np.ascontiguousarray(values, dtype=dtype)
    return {
        "dtype": dtype,
        "shape": list(raw.shape),
        "data": base64.b64encode(raw.data).decode("ascii"),
    }


def array_of(doc: dict[str, Any]) -> np.ndarray[Any, Any]:
    """The array of an NDArray object (a copy, writable). Raises ValueError when its bytes do
    not fill its shape."""
    dtype = np.dtype(doc["dtype"])
    shape = tuple(int(d) for d in doc["shape"])
    raw = base64.b64decode(doc["data"], validate=True)
    if len(raw) != dtype.itemsize * int(np.prod(shape, dtype=np.int64)):
        raise ValueError(f"array of {doc['dtype']} {list(shape)} has {len(raw)} bytes")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def to_doc(msg: Message) -> dict[str, Any]:
    """A message as a JSON document (its scalar fields, its arrays as NDArray objects)."""
    cls = type(msg)
    doc: dict[str, Any] = msg.model_dump(mode="json", exclude=set(cls.ARRAYS))
    for name, spec in cls.ARRAYS.items():
        doc[name] = array_doc(getattr(msg, name), spec.dtype)
    return doc


def from_doc(doc: dict[str, Any], cls: type[M]) -> M:
    """The message of kind `cls` a document holds, validated (pydantic's ValidationError, or
    ValueError for an array whose bytes do not fit it)."""
    fields = dict(doc)
    for name in cls.ARRAYS:
        if isinstance(fields.get(name), dict):
            fields[name] = array_of(fields[name])
    return cls.model_validate(fields)


@cache
def schema_of(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of `cls`'s documents: every field required (a default is filled in)."""
    hints = get_type_hints(cls, include_extras=True)
    properties: dict[str, Any] = {}
    defs: dict[str, Any] = {"NDArray": NDARRAY_SCHEMA}
    for name in cls.model_fields:
        if name in cls.ARRAYS:
            properties[name] = {"$ref": "#/$defs/NDArray"}
            continue
        field_schema = TypeAdapter(hints[name]).json_schema(ref_template="#/$defs/{model}")
        defs |= field_schema.pop("$defs", {})
        properties[name] = field_schema
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"coopsense.{cls.__name__}",
        "description": (cls.__doc__ or "").strip().split("\n\n")[0],
        "type": "object",
        "properties": properties,
        "required": list(cls.model_fields),
        "additionalProperties": False,
        "$defs": defs,
    }
