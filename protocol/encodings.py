"""The Zenoh encoding every payload of ours is published with: what it is, in words.

A payload is in one of three forms (docs/WIRE.md): the hot path's binary layout
(`protocol.wire`, format 2), a control-plane message's binary form or its JSON form
(`protocol.codec`). A binary payload opens with the bytes "CS", a format byte (1: the control
plane; 2: the hot path), a kind byte and a schema version byte; the JSON form opens with
`{"message":"<Name>","version":<schema>`. Its Zenoh encoding says the same for a tool that
knows only the key space:

    application/octet-stream;coopsense/<format>/<Name>/v<schema>   (binary)
    application/json;coopsense/control/<Name>/v<schema>            (JSON)

e.g. `application/octet-stream;coopsense/wire/TickMsg/v1` or
`application/json;coopsense/control/WorldState/v1`, <format> being `control` or `wire` and
<Name> the message's class in `protocol.messages` (control) or `protocol.frames` (wire).
A payload that is not ours (or is cut short) is `application/octet-stream;coopsense/unknown`
(`application/json;coopsense/unknown` if it is JSON).
"""

from __future__ import annotations

import re
from functools import lru_cache

from coopsense.protocol.frames import HOT_KINDS
from coopsense.protocol.messages import ALL_MESSAGES
from coopsense.protocol.wire import MAGIC

PREFIX = "application/octet-stream;coopsense"
UNKNOWN = f"{PREFIX}/unknown"
JSON_PREFIX = "application/json;coopsense"
JSON_UNKNOWN = f"{JSON_PREFIX}/unknown"
# how `codec.encode_json` opens every document it writes
_JSON_OPENING = re.compile(rb'\{"message":"([A-Za-z]{1,64})","version":(\d{1,3})[,}]')
_FORMATS = {1: "control", 2: "wire"}
_NAMES: dict[tuple[int, int], str] = {(1, m.KIND): m.__name__ for m in ALL_MESSAGES} | {
    (2, c.LAYOUT.kind): c.__name__ for c in HOT_KINDS
}
_CONTROL_NAMES = frozenset(m.__name__ for m in ALL_MESSAGES)


def encoding_of(payload: bytes) -> str:
    """The encoding of `payload`, from its opening: its first five bytes, or the name and
    version a JSON form opens with."""
    if payload[:1] == b"{":
        found = _JSON_OPENING.match(payload, 0, 100)
        return _json_encoding(found[1], int(found[2])) if found else JSON_UNKNOWN
    return _encoding(bytes(payload[:5]))


@lru_cache(maxsize=64)
def _json_encoding(name: bytes, version: int) -> str:
    if name.decode() not in _CONTROL_NAMES:
        return JSON_UNKNOWN
    return f"{JSON_PREFIX}/control/{name.decode()}/v{version}"


@lru_cache(maxsize=256)  # our payloads open in a few dozen ways
def _encoding(opening: bytes) -> str:
    if len(opening) < 5 or opening[:2] != MAGIC:
        return UNKNOWN
    fmt, kind, schema = opening[2], opening[3], opening[4]
    name = _NAMES.get((fmt, kind))
    if name is None:
        return UNKNOWN
    return f"{PREFIX}/{_FORMATS[fmt]}/{name}/v{schema}"
