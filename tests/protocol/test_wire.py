"""The hot path's block layout: as documented byte by byte, read back as views.

How parse refuses a broken header, directory or length is tested on the real kinds, field by
field, in test_frames.py."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.protocol.wire import Block, Layout, encode, parse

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
        st.floats(width=64)  # NaNs too: parse checks structure, not values
        if block.np_dtype.kind == "f"
        else st.integers(-(2**31), 2**31 - 1)
    )
    return shape.flatmap(
        lambda s: st.lists(values, min_size=int(np.prod(s)), max_size=int(np.prod(s))).map(
            lambda v: np.array(v, dtype=block.np_dtype).reshape(s)
        )
    )


@settings(max_examples=100, deadline=None, derandomize=True)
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
        assert got.tobytes() == chosen[name].tobytes()  # bit for bit: -0.0 and NaNs too
        assert not got.flags.writeable  # a view into the bytes, not a copy


def test_float_blocks_come_last_so_that_one_pass_checks_them_all() -> None:
    with pytest.raises(ValueError, match="highest ids"):
        Layout(1, 1, [Block(1, "x", "<f8"), Block(2, "y", "<i4")])
