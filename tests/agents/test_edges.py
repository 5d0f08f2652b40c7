"""Sums over edges, and the one order in which the streaming filter adds its credits."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.agents.edges import add_in_order, by_rank
from coopsense.agents.rows import put_rows, take_rows


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 6), max_size=40).map(sorted))
def test_by_rank_slices_hold_the_kth_of_every_run(dst: list[int]) -> None:
    arr = np.array(dst, dtype=np.int64)
    slices = by_rank(arr)
    assert sorted(np.concatenate(slices).tolist() if slices else []) == list(range(len(dst)))
    for k, s in enumerate(slices):
        assert len(set(arr[s].tolist())) == len(s)  # no receiver twice in a slice
        for pos in s.tolist():
            assert dst[:pos].count(dst[pos]) == k  # the k-th of its run


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 5), st.floats(-1e9, 1e9), st.floats(-1e9, 1e9)), max_size=30
    ).map(lambda rows: sorted(rows, key=lambda r: r[0]))
)
def test_credits_added_by_rank_are_the_credits_added_one_by_one(
    rows: list[tuple[int, float, float]],
) -> None:
    """Floating-point sums depend on their order: both ways add left to right, from zero."""
    dst = np.array([r[0] for r in rows], dtype=np.int64)
    values = np.array([[r[1], r[2]] for r in rows]).reshape(-1, 2)
    got = np.zeros((6, 2))
    add_in_order(got, ((dst[s], values[s]) for s in by_rank(dst)))
    plain = [[0.0, 0.0] for _ in range(6)]
    for d, y, z in rows:
        plain[d][0] += y
        plain[d][1] += z
    assert got.tolist() == plain


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 19), unique=True, max_size=20))
def test_row_helpers_read_and_write_what_fancy_indexing_does(cells: list[int]) -> None:
    rng = np.random.default_rng(len(cells))
    a, b = rng.normal(size=(20, 2)), rng.normal(size=(len(cells), 2))
    idx = np.array(cells, dtype=np.intp)
    assert np.array_equal(take_rows(a, idx), a[idx])
    plain = a.copy()
    plain[idx] = b
    put_rows(a, idx, b)
    assert np.array_equal(a, plain)
