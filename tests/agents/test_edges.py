"""agents/edges.py: sums over edge lists, and blocks expanded into their elements."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.agents.edges import Groups
from coopsense.protocol.frame_table import expand


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 50), st.integers(0, 6)), max_size=20))
def test_expand_lists_every_blocks_positions_block_by_block(blocks: list[tuple[int, int]]) -> None:
    starts = np.array([s for s, _ in blocks], dtype=np.int64)
    counts = np.array([c for _, c in blocks], dtype=np.int64)
    block, pos = expand(starts, counts)
    plain = [(k, s + i) for k, (s, c) in enumerate(blocks) for i in range(c)]
    assert list(zip(block.tolist(), pos.tolist(), strict=True)) == plain


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 5), st.floats(-1e6, 1e6)), max_size=30).map(sorted),
)
def test_a_runs_sum_is_the_same_whatever_other_runs_share_the_array(
    rows: list[tuple[int, float]],
) -> None:
    """Floating-point sums depend on their order, and numpy's is not left to right (the first
    row, then the rest pairwise): what the batch needs is that a row's sums are the ones it
    gets alone, wherever its run sits among the others'."""
    dst = np.array([d for d, _ in rows], dtype=np.int64)
    values = np.array([v for _, v in rows]).reshape(-1, 1) * np.ones((1, 2))
    got = Groups(dst, 6).sum(values) if rows else np.zeros((6, 2))
    for d in range(6):
        mine = values[dst == d]
        alone = Groups(np.zeros(len(mine), dtype=np.int64), 1).sum(mine)[0] if len(mine) else 0.0
        assert np.array_equal(got[d], np.broadcast_to(alone, (2,))), d
