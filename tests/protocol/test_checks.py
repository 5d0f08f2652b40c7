"""The vectorised checks say what the plain definitions say, on any input."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.protocol.checks import (
    Rejected,
    all_finite,
    at_least,
    ids_in,
    increasing_in_blocks,
    sorted_ids_in,
    strictly_increasing,
)

INTS = st.lists(st.integers(-(2**31), 2**31 - 1), max_size=40)
BOUNDS = st.sampled_from([0, 1, 20, 625, 2**31 - 1, 2**31])
DTYPES = st.sampled_from(["<i4", "<i8"])


def passes(check: object, *args: object) -> bool:
    try:
        check(*args)  # type: ignore[operator]
    except Rejected:
        return False
    return True


@settings(max_examples=300, deadline=None)
@given(INTS, BOUNDS, DTYPES)
def test_ids_in_says_what_min_and_max_say(values: list[int], bound: int, dtype: str) -> None:
    ids = np.array(values, dtype=dtype)
    plain = all(0 <= v < bound for v in values)
    assert passes(ids_in, "ids", ids, bound) == plain
    for v in values[:3]:  # the scalar path
        assert passes(ids_in, "id", v, bound) == (0 <= v < bound)


@settings(max_examples=300, deadline=None)
@given(INTS, BOUNDS, DTYPES)
def test_sorted_ids_in_is_increasing_and_in_range(
    values: list[int], bound: int, dtype: str
) -> None:
    ids = np.array(values, dtype=dtype)
    rising = all(a < b for a, b in itertools.pairwise(values))
    assert passes(sorted_ids_in, "ids", ids, bound) == (
        rising and all(0 <= v < bound for v in values)
    )
    assert passes(strictly_increasing, "ids", ids) == rising


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.integers(0, 50), max_size=6), max_size=6))
def test_increasing_in_blocks_checks_each_block_alone(blocks: list[list[int]]) -> None:
    values = np.array([v for b in blocks for v in b], dtype="<i4")
    sizes = np.array([len(b) for b in blocks], dtype="<i4")
    plain = all(all(x < y for x, y in itertools.pairwise(b)) for b in blocks)
    assert passes(increasing_in_blocks, "cells", values, sizes) == plain


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([1.7e308, -1.7e308]),  # finite values whose sum overflows
        ),
        max_size=12,
    )
)
def test_all_finite_says_what_isfinite_says(values: list[float]) -> None:
    a = np.array(values, dtype="<f8")
    assert all_finite(a) == bool(np.isfinite(a).all())
    assert all_finite(a.reshape(-1, 1)) == bool(np.isfinite(a).all())


@pytest.mark.parametrize("size", [3, 300])  # the short path and the numpy one
def test_at_least_finds_a_value_below_the_floor(size: int) -> None:
    values = np.zeros(size, dtype="<i8")
    assert passes(at_least, "x", values, 0)
    values[-1] = -1
    assert not passes(at_least, "x", values, 0)
    assert passes(at_least, "x", values, -1)
