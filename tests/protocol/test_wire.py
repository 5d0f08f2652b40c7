"""The hot path's block layout: as documented byte by byte, read back as views, never trusted."""

import contextlib
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.protocol.checks import Rejected
from coopsense.protocol.wire import DEFAULT_LIMITS, Block, Layout, Limits, encode, parse

LAYOUT = Layout(
    9, 3, [Block(1, "ids", "<i4"), Block(2, "links", "<i8", 2), Block(40, "sums", "<f8", 2)]
)
LAYOUTS = {9: LAYOUT}


def by_hand(ident: int, tick: int, blocks: list[tuple[int, bytes, int]]) -> bytes:
    """The bytes the module docstring describes, built without protocol.wire."""
    head = struct.pack(
        "<2sBBBBHIIIHH", b"CS", 2, 9, 3, 0, len(blocks), ident, 7, tick, 4, 5
    )  # magic, format, kind, schema, flags, k, id, incarnation, tick, round, degree
    directory = b"".join(struct.pack("<HHI", bid, 0, rows) for bid, _, rows in blocks)
    data = b"".join(raw + b"\0" * (-len(raw) % 8) for _, raw, _ in blocks)
    return head + directory + data


def test_the_layout_is_the_one_its_docstring_gives() -> None:
    ids = np.array([1, 4, 9], dtype="<i4")  # 12 bytes: padded to 16
    sums = np.arange(4, dtype="<f8").reshape(2, 2) / 3
    expected = by_hand(42, 1000, [(1, ids.tobytes(), 3), (40, sums.tobytes(), 2)])
    assert encode(LAYOUT, 42, 7, 1000, 4, 5, {"ids": ids, "sums": sums}) == expected
    header, blocks, floats = parse(expected, LAYOUTS, (9,))
    assert header == (9, 42, 7, 1000, 4, 5)
    assert blocks.keys() == {"ids", "sums"}  # an absent block has no entry
    assert np.array_equal(blocks["ids"], ids)
    assert np.array_equal(blocks["sums"], sums)
    assert floats is not None
    assert np.array_equal(floats, sums.ravel())


def arrays(block: Block) -> st.SearchStrategy[np.ndarray]:
    shape = st.integers(0, 9).map(lambda n: (n, block.width) if block.width > 1 else (n,))
    values = (
        st.floats(allow_nan=False, width=64)
        if block.np_dtype.kind == "f"
        else st.integers(-(2**31), 2**31 - 1)
    )
    return shape.flatmap(
        lambda s: st.lists(values, min_size=int(np.prod(s)), max_size=int(np.prod(s))).map(
            lambda v: np.array(v, dtype=block.np_dtype).reshape(s)
        )
    )


@settings(max_examples=100, deadline=None)
@given(
    st.fixed_dictionaries({}, optional={b.name: arrays(b) for b in LAYOUT.order}),
    st.integers(0, 2**32 - 1),
)
def test_any_blocks_round_trip_as_views_into_the_bytes(
    chosen: dict[str, np.ndarray], tick: int
) -> None:
    data = encode(LAYOUT, 1, 2, tick, 3, 4, chosen)
    assert len(data) % 8 == 0
    header, blocks, _ = parse(data, LAYOUTS, (9,))
    assert header.tick == tick
    present = {k for k, v in chosen.items() if len(v)}
    assert blocks.keys() == present
    for name in present:
        got = blocks[name]
        assert got.dtype == LAYOUT.by_name[name].np_dtype
        assert got.shape == chosen[name].shape
        assert np.array_equal(got, chosen[name])
        assert not got.flags.writeable  # a view into the bytes, not a copy


def good() -> bytes:
    return encode(LAYOUT, 1, 0, 5, 1, 0, {"ids": np.arange(3), "sums": np.ones((2, 2))})


def verdict(data: bytes, limits: Limits = DEFAULT_LIMITS, expect: tuple[int, ...] = (9,)) -> str:
    with pytest.raises(Rejected) as caught:
        parse(data, LAYOUTS, expect, limits)
    return caught.value.reason


def test_each_kind_of_broken_structure_is_refused_with_its_reason() -> None:
    data = good()
    assert verdict(data[:10]) == "truncated"
    assert verdict(data[:-8]) == "truncated"
    assert verdict(data + bytes(8)) == "malformed"
    assert verdict(b"XX" + data[2:]) == "bad-magic"
    assert verdict(data[:2] + b"\x01" + data[3:]) == "wrong-version"  # the control plane's
    assert verdict(data[:4] + b"\x04" + data[5:]) == "wrong-version"  # another schema
    assert verdict(data[:3] + b"\x08" + data[4:]) == "unknown-kind"
    assert verdict(data, expect=(8,)) == "unexpected-kind"
    assert verdict(data, Limits(max_bytes=len(data) - 1)) == "oversized"
    assert verdict(data, Limits(max_rows=2)) == "oversized"
    # the directory's two entries swapped: ids must increase
    swapped = data[:24] + data[32:40] + data[24:32] + data[40:]
    assert verdict(swapped) == "malformed"
    unknown = data[:24] + struct.pack("<HHI", 7, 0, 3) + data[32:]
    assert verdict(unknown) == "malformed"


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_no_flipped_byte_makes_parse_raise_anything_but_a_verdict(pos: int, value: int) -> None:
    data = bytearray(good())
    data[pos % len(data)] = value
    with contextlib.suppress(Rejected):
        parse(bytes(data), LAYOUTS, (9,))


def test_float_blocks_come_last_so_that_one_pass_checks_them_all() -> None:
    with pytest.raises(ValueError, match="highest ids"):
        Layout(1, 1, [Block(1, "x", "<f8"), Block(2, "y", "<i4")])
