"""The hot path's wire format: a fixed header, then a directory of named array blocks.

Every number is little-endian. A message is laid out as

    offset  size  field
    0       2     magic, the bytes "CS"
    2       1     format: 2 (this layout; format 1 is `protocol.codec`'s, for the control plane)
    3       1     kind (`protocol.frames`: 1 tick, 2 control, 3 beacon, 4 round frame, 6 batch,
                  7 delivery)
    4       1     schema version of that kind
    5       1     flags, 0
    6       2     k, the number of blocks present, u16
    8       4     id, u32: the sensor a tick is for, the sender of a control or a frame; 0 in
                  a batch or a delivery
    12      4     incarnation of the sender, u32 (0 where there is none)
    16      4     tick, u32
    20      2     round, u16 (0: the beacon round)
    22      2     degree, u16: the sender's |N_j| in a round frame; 0 elsewhere
    24      8 k   the directory, one entry per block present: block id u16, 0 u16, rows u32
    24+8k   ...   the blocks' data in directory order: rows x width items of the block's dtype,
                  then zero bytes up to the next multiple of 8

and ends where the last block's padding ends. Block ids come in increasing order; a block the
kind does not list is refused, and one that is absent has no rows. Each kind lists its blocks
(id, name, dtype, width) in `protocol.frames`; its float64 blocks have the highest ids, so they
come last and one pass over the message's tail finds any NaN in any of them.

`parse` checks the structure (lengths, ids, sizes, limits, and that the flags, each entry's
second field and the padding are 0) and returns numpy views into the
bytes, without copying; what the values must satisfy is the kind's own check. Nothing here
trusts the sender: every length is checked against the bytes present before anything is read.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.checks import Rejected

MAGIC = b"CS"
FORMAT = 2
HEADER = struct.Struct("<2sBBBBHIIIHH")
ENTRY_SIZE = 8
_ZEROS = bytes(8)
_PADS = [bytes(n) for n in range(8)]  # the padding of n bytes
_DIRECTORY = [f"<{'HHI' * k}" for k in range(32)]  # struct formats of small directories
_U16, _U32 = 0xFFFF, 0xFFFFFFFF

AnyArray = NDArray[Any]


@dataclass(frozen=True)
class Limits:
    """Hard limits on what a decoder accepts (this format's and `protocol.codec`'s)."""

    max_bytes: int = 16 * 1024 * 1024
    # protocol.codec's JSON header: a mission's history carries its whole fault log there
    # (a 30-minute nemesis logs about 1,000 entries, over 64 KiB)
    max_header_bytes: int = 4 * 1024 * 1024
    max_rows: int = 16 * 1024 * 1024  # rows of a block (a block of bytes may fill a message)


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class Block:
    """One named array of a kind: its id on the wire, its dtype and its width (1: a 1-D
    array; w > 1: rows of w columns)."""

    id: int
    name: str
    dtype: str
    width: int = 1
    np_dtype: np.dtype[Any] = field(init=False, repr=False, compare=False)
    row_bytes: int = field(init=False, repr=False, compare=False)
    empty: AnyArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        dt = np.dtype(self.dtype)
        empty = np.zeros((0, self.width) if self.width > 1 else 0, dtype=dt)
        empty.flags.writeable = False
        object.__setattr__(self, "np_dtype", dt)
        object.__setattr__(self, "row_bytes", dt.itemsize * self.width)
        object.__setattr__(self, "empty", empty)

    def view(self, data: bytes | memoryview, offset: int, rows: int) -> AnyArray:
        arr = np.frombuffer(data, dtype=self.np_dtype, count=rows * self.width, offset=offset)
        return arr.reshape(rows, self.width) if self.width > 1 else arr


class Layout:
    """The blocks of one kind, by id and by name, with the kind and its schema version."""

    def __init__(self, kind: int, version: int, blocks: Sequence[Block]) -> None:
        self.kind, self.version = kind, version
        self.order = tuple(sorted(blocks, key=lambda b: b.id))
        self.by_id = {b.id: b for b in self.order}
        self.by_name = {b.name: b for b in self.order}
        floats = [b for b in self.order if b.np_dtype == np.float64]
        if floats and any(b.id > floats[0].id for b in self.order if b not in floats):
            raise ValueError(f"kind {kind}: float64 blocks must have the highest ids")
        # what `parse` needs of each block id, at hand: (name, dtype, width, bytes per row, float)
        self.read_as = {
            b.id: (b.name, b.np_dtype, b.width, b.row_bytes, b.np_dtype == np.float64)
            for b in self.order
        }


class Header(NamedTuple):
    """The fixed fields every message of this format carries."""

    kind: int
    ident: int
    incarnation: int
    tick: int
    round: int
    degree: int


class Parsed(NamedTuple):
    """What `parse` read: the header, the blocks present (views into the bytes), and the
    message's float64 tail (every float block end to end) for one finiteness check."""

    header: Header
    blocks: dict[str, AnyArray]
    floats: NDArray[np.float64] | None


def check_opening(magic: bytes, fmt: int, expected: int) -> None:
    """Every coopsense message, of either format, opens with MAGIC and its format number:
    refuse any other opening (bad-magic), or another format (wrong-version)."""
    if magic != MAGIC:
        raise Rejected("bad-magic")
    if fmt != expected:
        raise Rejected("wrong-version", f"format {fmt}, expected {expected}")


def encode(
    layout: Layout,
    ident: int,
    incarnation: int,
    tick: int,
    round_: int,
    degree: int,
    blocks: Mapping[str, AnyArray],
) -> bytes:
    """The bytes of a message of `layout`'s kind; empty blocks are left out."""
    entries: list[int] = []
    parts: list[Any] = []
    for b in layout.order:
        a = blocks.get(b.name)
        if a is None or not len(a):
            continue
        if a.dtype != b.np_dtype or not a.flags.c_contiguous:
            a = np.ascontiguousarray(a, dtype=b.np_dtype)
        entries += (b.id, 0, len(a))
        parts.append(a)  # a C-contiguous array joins as its raw bytes
        pad = -a.nbytes % 8
        if pad:
            parts.append(_ZEROS[:pad])
    k = len(entries) // 3
    if not (0 <= ident <= _U32 and 0 <= incarnation <= _U32 and 0 <= tick <= _U32):
        raise ValueError("id, incarnation and tick must fit in 32 bits")
    if not (0 <= round_ <= _U16 and 0 <= degree <= _U16):
        raise ValueError("round and degree must fit in 16 bits")
    head = HEADER.pack(
        MAGIC, FORMAT, layout.kind, layout.version, 0, k, ident, incarnation, tick, round_, degree
    )
    return b"".join([head, struct.pack(f"<{'HHI' * k}", *entries), *parts])


def peek(data: bytes | memoryview) -> Header | None:
    """The header of a message of this format, unchecked beyond its magic and format; None if
    it is not one."""
    if len(data) < HEADER.size:
        return None
    magic, fmt, kind, _, _, _, ident, inc, tick, round_, degree = HEADER.unpack_from(data)
    if magic != MAGIC or fmt != FORMAT:
        return None
    return Header(kind, ident, inc, tick, round_, degree)


def parse(
    data: bytes | memoryview,
    layouts: Mapping[int, Layout],
    expect: tuple[int, ...],
    limits: Limits = DEFAULT_LIMITS,
) -> Parsed:
    """The header and blocks of a message of one of the `expect`ed kinds; raises Rejected
    (truncated, oversized, malformed, bad-magic, wrong-version, unknown-kind,
    unexpected-kind) on anything else."""
    size = len(data)
    layout, k, header = _preamble(data, size, layouts, expect, limits)
    offset = HEADER.size + ENTRY_SIZE * k
    if offset > size:
        raise Rejected("truncated", "directory")
    entries = struct.unpack_from(
        _DIRECTORY[k] if k < len(_DIRECTORY) else f"<{'HHI' * k}", data, HEADER.size
    )
    read_as, max_rows = layout.read_as, limits.max_rows
    raw = np.frombuffer(data, dtype=np.uint8)  # every block is a view of a slice of it
    blocks: dict[str, AnyArray] = {}
    floats_at = -1
    last = -1
    padded: list[int] = []  # where each padding that is not empty starts
    for e in range(0, 3 * k, 3):
        block_id, rows = entries[e], entries[e + 2]
        spec = read_as.get(block_id)
        if spec is None or block_id <= last:
            raise Rejected("malformed", f"block {block_id} unknown or out of order")
        if entries[e + 1]:
            raise Rejected("malformed", f"block {block_id}: its entry's reserved u16 is not 0")
        last = block_id
        name, dtype, width, row_bytes, is_float = spec
        if rows > max_rows:
            raise Rejected("oversized", f"block {name}")
        nbytes = rows * row_bytes
        if offset + nbytes > size:
            raise Rejected("truncated", f"block {name}")
        if is_float and floats_at < 0:
            floats_at = offset
        arr = raw[offset : offset + nbytes].view(dtype)
        blocks[name] = arr.reshape(rows, width) if width > 1 else arr
        offset += nbytes
        if nbytes & 7:
            padded.append(offset)
            offset += 8 - (nbytes & 7)
    if offset != size:
        raise Rejected("malformed", "bytes after the last block")
    if padded:  # every length is checked by now: the padding is there, and must be 0
        _zero_padding(data, padded)
    tail = None
    if floats_at >= 0:
        tail = raw[floats_at:].view("<f8")
    return Parsed(header, blocks, tail)


def _zero_padding(data: bytes | memoryview, padded: list[int]) -> None:
    """Raise Rejected('malformed') unless the bytes from each of `padded` up to the next
    multiple of 8 are 0."""
    if type(data) is bytes:
        for at in padded:
            if not data.startswith(_PADS[-at & 7], at):  # no slice to build
                raise Rejected("malformed", "a block's padding is not zero bytes")
    else:
        for at in padded:
            if data[at : (at | 7) + 1] != _PADS[-at & 7]:
                raise Rejected("malformed", "a block's padding is not zero bytes")


def _preamble(
    data: bytes | memoryview,
    size: int,
    layouts: Mapping[int, Layout],
    expect: tuple[int, ...],
    limits: Limits,
) -> tuple[Layout, int, Header]:
    """`parse`'s checks of the fixed header: its layout, k, and the header's fields."""
    if size > limits.max_bytes:
        raise Rejected("oversized", f"{size} bytes")
    if size < HEADER.size:
        raise Rejected("truncated", "shorter than the header")
    magic, fmt, kind, version, flags, k, ident, inc, tick, round_, degree = HEADER.unpack_from(data)
    check_opening(magic, fmt, FORMAT)
    layout = layouts.get(kind)
    if layout is None:
        raise Rejected("unknown-kind", str(kind))
    if kind not in expect:
        raise Rejected("unexpected-kind", str(kind))
    if version != layout.version:
        raise Rejected("wrong-version", f"kind {kind} schema {version}, expected {layout.version}")
    if flags:
        raise Rejected("malformed", f"flags {flags}, expected 0")
    return layout, k, Header(kind, ident, inc, tick, round_, degree)
