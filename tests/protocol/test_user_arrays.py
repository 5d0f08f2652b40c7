"""protocol/user_arrays.py: the user filters' section of a round frame."""

from __future__ import annotations

import numpy as np
import pytest

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.frames import RoundFrame, read_frame
from coopsense.protocol.user_arrays import Section, declared, pack, unpack

CTX = Context(n_sensors=4, n_cells=10, dims=2, user_filters=3)


def sections() -> dict[int, Section]:
    return {
        0: Section(
            np.array([1, 4]), {"x": np.array([0.5, -0.0]), "yz": np.arange(4.0).reshape(2, 2)}
        ),
        2: Section(
            np.array([9]),
            {"w": np.array([7.0]), "to": np.array([-(2**62), 3, 2**62]), "e": np.zeros((0, 2))},
        ),
    }


def test_sections_travel_in_a_round_frame_and_come_back_bit_for_bit() -> None:
    sent = sections()
    frame = RoundFrame(1, 5, pack(sent), round_=2, degree=1)
    got = unpack(read_frame(frame.encode(), CTX).blocks)
    assert sorted(got) == [0, 2]
    for slot, section in sent.items():
        assert got[slot].cells.tolist() == section.cells.tolist()
        assert list(got[slot].arrays) == list(section.arrays)
        for name, values in section.arrays.items():
            assert got[slot].arrays[name].tobytes() == values.tobytes()
            assert got[slot].arrays[name].shape == values.shape
    assert got[2].arrays["to"].dtype == np.int64
    assert declared(got[0], [("x", 1), ("yz", 2)])
    assert not declared(got[0], [("x", 1), ("yz", 3)])
    assert not declared(got[0], [("yz", 2), ("x", 1)])
    assert declared(got[2], [("w", 1)], [("to", ("int64", 1)), ("e", ("float64", 2))])
    assert not declared(got[2], [("w", 1)], [("to", ("float64", 1)), ("e", ("float64", 2))])
    assert not declared(got[2], [("w", 1), ("to", 1)], [("e", ("float64", 2))])
    assert not declared(got[2], [("w", 1)], [("to", ("int64", 1))])


def test_a_slot_past_the_user_filters_of_the_swarm_is_out_of_range() -> None:
    frame = RoundFrame(1, 5, pack(sections()), round_=2, degree=1)
    with pytest.raises(Rejected) as err:
        read_frame(frame.encode(), Context(4, 10, 2, user_filters=2))
    assert err.value.reason == "out-of-range"


def test_a_frame_without_user_filters_carries_no_section() -> None:
    frame = RoundFrame(1, 5, pack({}), round_=2, degree=1)
    assert unpack(read_frame(frame.encode(), CTX).blocks) == {}


def test_a_section_that_names_an_array_twice_is_refused() -> None:
    blocks = pack({0: Section(np.array([1]), {"a": np.zeros(1), "b": np.ones(1)})})
    blocks["user.names"] = np.frombuffer(b"aa", dtype=np.uint8)  # a, then a again
    frame = RoundFrame(1, 5, blocks, round_=2, degree=1)
    with pytest.raises(Rejected, match="twice") as err:
        read_frame(frame.encode(), CTX)
    assert err.value.reason == "invalid"
