"""The swarm's streaming filter (broker_sim.stream_reference) against a plain dense one.

The reference works only where the numbers move (the dirty cells of each link), keeps its
links in slots and credits through a scratch array. Here the same filter is written the
plain way: every link carries sigma - rho on every cell, each receiver adds its senders'
differences one after another, every sum of the books is a loop. On random swarms (links
coming and going, frames and handshakes lost) the two must agree to the last bit.
"""

import numpy as np
import pytest

from coopsense.agents.push import push_cells, refresh_phase
from coopsense.agents.streaming import epoch_of
from coopsense.broker_sim.stream_reference import RunningSumSwarm, _sequential_sum
from coopsense.protocol.scenario import Scenario


def one_by_one(rows: np.ndarray) -> np.ndarray:
    """(y, z) rows summed in a loop, first to last."""
    total = np.zeros(2)
    for r in rows.reshape(-1, 2):
        total = total + r
    return total


class Dense:
    """The swarm filter, dense and in loops: the straightforward reading of agents.streaming."""

    def __init__(self, n: int, c: int, sc: Scenario) -> None:
        self.n, self.c = n, c
        self.tolerance, self.refresh = sc.consensus.push_tolerance, sc.consensus.push_refresh
        self.phase = refresh_phase(np.arange(n, dtype=np.int64), c, self.refresh)
        self.mass, self.sigma = np.zeros((n, c, 2)), np.zeros((n, c, 2))
        self.last_pushed = np.full((n, c), np.nan)
        self.links: list[tuple[int, int]] = []  # (sender j, receiver i), sorted by (i, j)
        self.rho: list[np.ndarray] = []
        # dead links (j, i, rest, seq i first heard j after the close or None), by (j, i)
        self.closing: list[tuple[int, int, np.ndarray, int | None]] = []
        self.stranded, self.reclaimed = np.zeros(2), np.zeros(2)

    def inject(
        self, sensor: np.ndarray, cell: np.ndarray, value: np.ndarray, var: np.ndarray
    ) -> None:
        for s, c, v, w in zip(sensor.tolist(), cell.tolist(), value, var, strict=True):
            self.mass[s, c] += [v / w, 1.0 / w]

    def relink(self, links: list[tuple[int, int]]) -> None:
        new = sorted(set(links), key=lambda jl: (jl[1], jl[0]))
        old = dict(zip(self.links, self.rho, strict=True))
        for (j, i), rho in old.items():
            if (j, i) not in new:
                rest = self.sigma[j] - rho
                self.stranded = self.stranded + one_by_one(rest)
                self.closing.append((j, i, rest, None))
        self.closing.sort(key=lambda x: (x[0], x[1]))
        self.rho = [old[k].copy() if k in old else self.sigma[k[0]].copy() for k in new]
        self.links = new

    def round(self, delivered: np.ndarray, counter: int) -> None:
        degree = np.zeros(self.n)
        for j, _ in self.links:
            degree[j] += 1
        push, est = push_cells(
            self.mass, self.last_pushed, degree > 0, counter, self.phase, self.tolerance,
            self.refresh,
        )  # fmt: skip
        for j, c in zip(*np.nonzero(push), strict=True):
            share = self.mass[j, c] / (1.0 + degree[j])
            self.mass[j, c], self.sigma[j, c] = share, self.sigma[j, c] + share
            self.last_pushed[j, c] = est[j, c]
        totals = np.zeros((self.n, self.c, 2))
        for k, (j, i) in enumerate(self.links):  # by receiver, its senders ascending
            if delivered[k]:
                totals[i] = totals[i] + (self.sigma[j] - self.rho[k])
                self.rho[k] = self.sigma[j].copy()
        self.mass = self.mass + totals

    def handshake(self, seq: int, heard: set[tuple[int, int]]) -> None:
        """`heard`: the (sender, receiver) pairs whose frame arrived this round."""
        back, kept, settled = np.zeros((self.n, self.c, 2)), [], []
        for j, i, rest, noticed in self.closing:
            if noticed is not None and noticed < seq and (i, j) in heard:
                back[j] = back[j] + rest  # each sender's, in close order, from 0
                settled.append(rest)
            else:
                kept.append((j, i, rest, seq if noticed is None and (j, i) in heard else noticed))
        if settled:
            self.mass = self.mass + back
            total = one_by_one(np.array(settled))
            self.stranded, self.reclaimed = self.stranded - total, self.reclaimed + total
        self.closing = kept

    def in_flight(self) -> np.ndarray:
        owed = [self.sigma[j] - r for (j, _), r in zip(self.links, self.rho, strict=True)]
        return one_by_one(np.array(owed))

    def held(self) -> np.ndarray:
        return one_by_one(self.mass)


def assert_same(swarm: RunningSumSwarm, dense: Dense) -> None:
    assert np.array_equal(swarm.mass, dense.mass)
    assert np.array_equal(swarm.sigma, dense.sigma)
    assert np.array_equal(swarm.last_pushed, dense.last_pushed, equal_nan=True)
    assert list(zip(swarm.src.tolist(), swarm.dst.tolist(), strict=True)) == dense.links
    assert np.array_equal(swarm.rho, np.array(dense.rho).reshape(swarm.rho.shape))
    assert np.array_equal(swarm.stranded, dense.stranded)
    assert np.array_equal(swarm.reclaimed, dense.reclaimed)
    assert len(swarm.closing) == len(dense.closing)
    assert np.array_equal(swarm.in_flight(), dense.in_flight())
    assert np.array_equal(swarm.held(), dense.held())


@pytest.mark.parametrize("seed", range(8))
def test_the_sparse_filter_equals_the_dense_one_to_the_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, c, rounds = int(rng.integers(2, 7)), int(rng.integers(4, 40)), 3
    tolerance = [0.0, 1e-3, 0.05][seed % 3]
    sc = Scenario.model_validate(
        {"consensus": {"iterations": rounds, "push_tolerance": tolerance, "push_refresh": 3}}
    )
    swarm, dense = RunningSumSwarm(n, c, sc), Dense(n, c, sc)
    pairs = [(j, i) for j in range(n) for i in range(n) if i != j]
    links: set[tuple[int, int]] = set()
    for t in range(25):
        # at most one reading per sensor and cell (the swarm adds a cell's readings up first)
        flat = rng.choice(n * c, size=int(rng.integers(0, 3 * n)), replace=False)
        k, sensor, cell = len(flat), flat // c, flat % c
        value = rng.normal(size=k) * 10.0 ** rng.integers(-3, 3, k)
        var = rng.uniform(0.1, 2.0, k)
        swarm.inject(sensor, cell, value, var)
        dense.inject(sensor, cell, value, var)
        # links come and go, heard in any order (j -> i is i heard by j: heard_src i)
        links = {p for p in pairs if (rng.random() < 0.8 if p in links else rng.random() < 0.25)}
        order = rng.permutation(len(links))
        chosen = [sorted(links)[o] for o in order]
        j = np.array([p[0] for p in chosen], dtype=np.int64)
        i = np.array([p[1] for p in chosen], dtype=np.int64)
        swarm.relink(i, j)
        dense.relink(chosen)
        for r in range(1, rounds + 1):
            delivered = rng.random(len(swarm.src)) < 0.7
            swarm.round(None if seed == 0 else delivered, t * rounds + r - 1)
            dense.round(np.ones_like(delivered) if seed == 0 else delivered, t * rounds + r - 1)
            # the in-range pairs (sorted by dst, src) and which of their frames arrived
            geo = sorted((p for p in pairs if rng.random() < 0.6), key=lambda p: (p[1], p[0]))
            ok = rng.random(len(geo)) < 0.7
            geo_src = np.array([p[0] for p in geo], dtype=np.int64)
            geo_dst = np.array([p[1] for p in geo], dtype=np.int64)
            swarm._handshake(epoch_of(t, r), ok, geo_src, geo_dst)
            dense.handshake(epoch_of(t, r), {p for p, o in zip(geo, ok, strict=True) if o})
            assert_same(swarm, dense)
    assert swarm.pushed > 0


def test_a_sum_over_a_leading_axis_is_sequential() -> None:
    """What the books' bit-equality rests on: numpy sums rows of (y, z) one after another
    (skipping rows of zeros changes nothing), as `_sequential_sum` does."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        rows = rng.normal(size=(int(rng.integers(1, 3000)), 2)) * 10.0 ** rng.integers(-8, 8)
        rows[rng.random(len(rows)) < 0.5] = 0.0
        assert np.array_equal(rows.sum(axis=0), one_by_one(rows))
        assert np.array_equal(_sequential_sum(rows), one_by_one(rows))
        assert np.array_equal(_sequential_sum(rows[rows[:, 1] != 0]), one_by_one(rows))
