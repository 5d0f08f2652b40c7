"""The Zenoh encoding every payload of ours is published with: what it is, in words.

Every payload starts with the bytes "CS", a format byte (1: the control plane,
`protocol.codec`; 2: the hot path, `protocol.wire`), a kind byte and a schema version byte
(docs/WIRE.md). Its Zenoh encoding says the same for a tool that knows only the key space:

    application/octet-stream;coopsense/<format>/<Name>/v<schema>

e.g. `application/octet-stream;coopsense/wire/TickMsg/v1` or
`application/octet-stream;coopsense/control/MapReply/v1`, <format> being `control` or `wire`
and <Name> the message's class in `protocol.messages` (control) or `protocol.frames` (wire).
A payload that is not ours (or is cut short) is `application/octet-stream;coopsense/unknown`.
"""

from __future__ import annotations

from functools import lru_cache

from coopsense.protocol.frames import HOT_KINDS
from coopsense.protocol.messages import ALL_MESSAGES
from coopsense.protocol.wire import MAGIC

PREFIX = "application/octet-stream;coopsense"
UNKNOWN = f"{PREFIX}/unknown"
_FORMATS = {1: "control", 2: "wire"}
_NAMES: dict[tuple[int, int], str] = {(1, m.KIND): m.__name__ for m in ALL_MESSAGES} | {
    (2, c.LAYOUT.kind): c.__name__ for c in HOT_KINDS
}


def encoding_of(payload: bytes) -> str:
    """The encoding of `payload`, from its first five bytes."""
    return _encoding(bytes(payload[:5]))


@lru_cache(maxsize=256)  # our payloads open in a few dozen ways
def _encoding(opening: bytes) -> str:
    if len(opening) < 5 or opening[:2] != MAGIC:
        return UNKNOWN
    fmt, kind, schema = opening[2], opening[3], opening[4]
    name = _NAMES.get((fmt, kind))
    if name is None:
        return UNKNOWN
    return f"{PREFIX}/{_FORMATS[fmt]}/{name}/v{schema}"
