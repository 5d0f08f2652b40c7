import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.agents.consensus import (
    consensus_step,
    design1_bound,
    design1_weights,
    design2_bound,
    design2_self_weights,
    design2_weights,
    metropolis_weights,
    ratio_estimate,
    self_weights,
)
from coopsense.agents.edges import Groups

FloatArray = np.ndarray


def random_connected_graph(n: int, extra: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (both ways) of a random spanning tree plus extra edges, sorted by dst."""
    rng = np.random.default_rng(seed)
    pairs = {(int(rng.integers(0, k)), k) for k in range(1, n)}
    for _ in range(extra):
        a, b = rng.integers(0, n, size=2)
        if a != b:
            pairs.add((int(min(a, b)), int(max(a, b))))
    i = np.array([p[0] for p in pairs] + [p[1] for p in pairs], dtype=np.int64)
    j = np.array([p[1] for p in pairs] + [p[0] for p in pairs], dtype=np.int64)
    order = np.lexsort((i, j))
    return i[order], j[order]


def as_matrix(n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> FloatArray:
    m = np.zeros((n, n))
    m[dst, src] = w
    m[np.diag_indices(n)] = self_weights(dst, w, n)
    return m


def iterate(
    x0: FloatArray, src: np.ndarray, dst: np.ndarray, w: np.ndarray, rounds: int
) -> FloatArray:
    """x(rounds) of eq 11, x(l+1) = W x(l); that consensus_step is W x is tested below."""
    m = as_matrix(len(x0), src, dst, w)
    return np.asarray(np.linalg.matrix_power(m, rounds) @ x0)


graphs = st.tuples(st.integers(2, 25), st.integers(0, 40), st.integers(0, 2**31))


def test_weights_match_hand_values() -> None:
    # eq 15: c1 / (V_i + V_j); eq 21: c2 / V_i; eq 20: (1 - w_ii) / |N_i|; eq 27
    assert design1_weights(np.array([0.5]), np.array([0.25]), 0.3)[0] == 0.3 / 0.75
    assert design2_self_weights(np.array([0.5]), 0.1)[0] == 0.2
    assert design2_weights(np.array([0.2]), np.array([4.0]))[0] == 0.2
    assert metropolis_weights(np.array([2.0]), np.array([5.0]))[0] == 1.0 / 6.0
    # bounds (19) and (24) with c_v = 0.01, r_s = 2, |N_i| = 4
    assert math.isclose(design1_bound(0.01, 2.0, 4), 2 * 0.01 / (4.0 * 4))
    assert math.isclose(design2_bound(0.01, 2.0), 0.0025)


def test_consensus_step_is_eq_7_by_hand() -> None:
    # node 0 hears 1 and 2 with weights 0.2 and 0.3: x0 <- 0.5 x0 + 0.2 x1 + 0.3 x2
    x = np.array([1.0, 2.0, 4.0])
    src, dst, w = np.array([1, 2]), np.array([0, 0]), np.array([0.2, 0.3])
    out = consensus_step(x, Groups(dst, 3), x[src], w)
    assert np.allclose(out, [0.5 * 1 + 0.2 * 2 + 0.3 * 4, 2.0, 4.0])


@settings(max_examples=40, deadline=None)
@given(graphs)
def test_consensus_step_is_the_matrix_form_of_eq_11(graph: tuple[int, int, int]) -> None:
    n, extra, seed = graph
    src, dst = random_connected_graph(n, extra, seed)
    rng = np.random.default_rng(seed)
    x, w = rng.normal(size=(n, 3)), rng.uniform(0, 1.0 / n, len(src))
    stepped = consensus_step(x, Groups(dst, n), x[src], w)
    assert np.allclose(stepped, as_matrix(n, src, dst, w) @ x, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(graphs)
def test_cf1_and_cf2_rows_sum_to_one_and_stay_nonnegative(graph: tuple[int, int, int]) -> None:
    n, extra, seed = graph
    src, dst = random_connected_graph(n, extra, seed)
    rng = np.random.default_rng(seed)
    c_v, r_s = 0.01, 2.0
    v = (rng.uniform(0, r_s, n) ** 2 + c_v) / r_s**2
    deg = np.bincount(dst, minlength=n).astype(float)
    c1 = 0.99 * design1_bound(c_v, r_s, int(deg.max()))
    c2 = 0.99 * design2_bound(c_v, r_s)
    w2_self = design2_self_weights(v, c2)
    level = rng.normal()
    for w in (
        design1_weights(v[dst], v[src], c1),
        design2_weights(w2_self[dst], deg[dst]),
        metropolis_weights(deg[dst], deg[src]),
    ):
        # eq 13, W 1 = 1, judged through the step itself: sensors that agree stay agreed
        agreed = np.full((n, 1), level)
        stepped = consensus_step(agreed, Groups(dst, n), agreed[src], w)
        assert np.allclose(stepped, level, rtol=1e-12, atol=0)
        # and no weight is negative: the edges' and w_ii = 1 - sum_j w_ij (eq 14), whose sums
        # are taken here, not by the code under test
        assert w.min() >= 0.0
        assert np.bincount(dst, weights=w, minlength=n).max() <= 1.0
    # design 2's vertex weights are the ones eq 21 sets
    assert np.allclose(
        np.diag(as_matrix(n, src, dst, design2_weights(w2_self[dst], deg[dst]))), w2_self
    )


@settings(max_examples=30, deadline=None)
@given(graphs)
def test_cf2_metropolis_converges_to_the_average(graph: tuple[int, int, int]) -> None:
    n, extra, seed = graph
    src, dst = random_connected_graph(n, extra, seed)
    deg = np.bincount(dst, minlength=n).astype(float)
    y0 = np.random.default_rng(seed).uniform(0, 1, n)
    y = iterate(y0, src, dst, metropolis_weights(deg[dst], deg[src]), 20_000)
    assert np.allclose(y, y0.mean(), rtol=1e-8, atol=1e-10)


@settings(max_examples=30, deadline=None)
@given(graphs)
def test_ratio_filter_converges_to_the_weighted_average_of_eq_8(
    graph: tuple[int, int, int],
) -> None:
    n, extra, seed = graph
    src, dst = random_connected_graph(n, extra, seed)
    rng = np.random.default_rng(seed)
    m, v = rng.normal(10, 3, n), rng.uniform(0.01, 1.0, n)
    deg = np.bincount(dst, minlength=n).astype(float)
    w = metropolis_weights(deg[dst], deg[src])
    a = iterate(m / v, src, dst, w, 20_000)
    b = iterate(1.0 / v, src, dst, w, 20_000)
    assert np.allclose(ratio_estimate(a, b), np.sum(m / v) / np.sum(1 / v), rtol=1e-9)


def test_design1_converges_to_the_plain_mean_not_the_weighted_one() -> None:
    """DESIGN.md §3.1: design 1 is doubly stochastic, so it forgets the variances (the defect)."""
    src, dst = random_connected_graph(12, 15, seed=3)
    rng = np.random.default_rng(3)
    m, v = rng.normal(10, 3, 12), (rng.uniform(0, 2, 12) ** 2 + 0.01) / 4
    deg = np.bincount(dst, minlength=12)
    w = design1_weights(v[dst], v[src], 0.9 * design1_bound(0.01, 2.0, int(deg.max())))
    x = iterate(m, src, dst, w, 200_000)
    assert np.allclose(x, m.mean(), rtol=1e-7)
    weighted = np.sum(m / v) / np.sum(1 / v)
    assert abs(x[0] - weighted) > 0.1


def test_design2_converges_to_the_left_perron_average() -> None:
    """DESIGN.md §3.1: design 2 is row-stochastic only; its limit weights by degree, not by 1/V."""
    src, dst = random_connected_graph(12, 15, seed=4)
    rng = np.random.default_rng(4)
    m, v = rng.normal(10, 3, 12), (rng.uniform(0, 2, 12) ** 2 + 0.01) / 4
    deg = np.bincount(dst, minlength=12).astype(float)
    w_self = design2_self_weights(v, 0.9 * design2_bound(0.01, 2.0))
    w = design2_weights(w_self[dst], deg[dst])
    x = iterate(m, src, dst, w, 100_000)
    mat = as_matrix(12, src, dst, w)
    vals, vecs = np.linalg.eig(mat.T)
    pi = np.real(vecs[:, np.argmin(np.abs(vals - 1.0))])
    pi /= pi.sum()
    assert np.allclose(x, pi @ m, rtol=1e-8)
    weighted = np.sum(m / v) / np.sum(1 / v)
    assert abs(x[0] - weighted) > 0.1


def test_ratio_estimate_is_nan_without_mass() -> None:
    out = ratio_estimate(np.array([2.0, 0.0]), np.array([4.0, 0.0]))
    assert out[0] == 0.5
    assert np.isnan(out[1])
