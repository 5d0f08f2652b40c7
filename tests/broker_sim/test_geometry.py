import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.broker_sim.geometry import (
    _pairs_dense,
    _pairs_swept,
    directed_edges,
    pairs_within,
)


def brute_pairs(q: np.ndarray, r: float) -> set[tuple[int, int]]:
    n = len(q)
    return {(i, j) for i in range(n) for j in range(i + 1, n) if np.linalg.norm(q[i] - q[j]) <= r}


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 60),
    dims=st.sampled_from([2, 3]),
    r=st.floats(0.05, 3.0),
    seed=st.integers(0, 2**31),
)
def test_pairs_within_equals_brute_force(n: int, dims: int, r: float, seed: int) -> None:
    q = np.random.default_rng(seed).uniform(-3, 3, size=(n, dims))
    want = brute_pairs(q, r)
    for i, j in (pairs_within(q, r), _pairs_dense(q, r), _pairs_swept(q, r)):
        assert set(zip(i.tolist(), j.tolist(), strict=True)) == want
        assert len(i) == len(want)
    i, j = pairs_within(q, r)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == sorted(want)


def test_directed_edges_go_both_ways_sorted_by_destination() -> None:
    q = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [1.5, 0.0]])
    src, dst = directed_edges(q, 1.2)
    got = list(zip(src.tolist(), dst.tolist(), strict=True))
    assert got == [(1, 0), (0, 1), (3, 1), (1, 3)]
