"""agents/sensor_rows.py: the batch maths against the plain oracle (tests/agents/oracle.py), on
small swarms that move (links come and go), lose frames and crash; and a row's isolation.

The swarm here is driven by hand: random walks, random readings, random losses, so that every
path of the maths is taken. The batch runs split over two batches of rows, as two hosts would;
the oracle runs sensor by sensor, each frame carrying everything.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from coopsense.agents.flocking import FlockingParams
from coopsense.agents.sensor_rows import Readings, SensorRows
from coopsense.agents.stream_books import stranded_mass, swarm_mass_error
from coopsense.protocol.frame_table import FrameTable, concat
from coopsense.protocol.scenario import Scenario
from tests.agents.oracle import (
    PlainFrame,
    PlainLinks,
    PlainPaper,
    PlainRatio,
    PlainStream,
    plain_control,
    seq_of,
)

Floats = NDArray[np.float64]
Ints = NDArray[np.int64]
N, ROUNDS = 6, 3


def scenario(tolerance: float, maps: object = "all") -> Scenario:
    return Scenario.model_validate(
        {
            "sensors": {"count": N},
            "grid": {"cells_x": 8, "cells_y": 5},
            "consensus": {
                "maps": maps,
                "iterations": ROUNDS,
                "push_tolerance": tolerance,
                "push_refresh": 5,
                "link_hold_ticks": 2,
                # the oracle's frames are whole (a budget's cut frames: test_stream_budget.py)
                "frame_bytes": None,
            },
        }
    )


@dataclass
class Oracle:
    """Every sensor's plain filters."""

    sc: Scenario
    stream: list[PlainStream] = field(init=False)
    links: list[PlainLinks] = field(init=False)
    fused: dict[str, Floats] = field(init=False)  # per-tick filters' sums, (n, C) each

    def __post_init__(self) -> None:
        sc, c = self.sc, self.sc.grid.n_cells
        cons = sc.consensus
        self.stream = [self._stream(i) for i in range(N)]
        self.links = [
            PlainLinks(i, cons.link_hold_ticks, sc.sensors.comm_range, sc.dt) for i in range(N)
        ]
        keys = [f"{f}.{p}" for f in ("design1", "design2", "ratio") for p in ("num", "den")]
        self.fused = {k: np.zeros((N, c)) for k in keys}

    def _stream(self, i: int) -> PlainStream:
        cons = self.sc.consensus
        s = self.sc.sensors  # a millionth of one reading's least information, over the swarm
        least = 1e-6 / (1.0 + s.c_v / s.sensing_range**2) / s.count
        return PlainStream(
            i, self.sc.grid.n_cells, cons.iterations, cons.push_tolerance, cons.push_refresh, least
        )

    def crash(self, j: int, tick: int) -> None:
        """j starts again from its own readings; its fusion is gone; everyone undoes it."""
        own = self.stream[j].own.copy()
        self.stream[j] = self._stream(j)
        self.stream[j].mass = own.copy()
        self.stream[j].own = own
        self.stream[j].since = seq_of(tick, 0)
        self.links[j] = PlainLinks(j, self.links[j].hold, self.links[j].r, self.links[j].dt)
        for v in self.fused.values():
            v[j] = 0.0
        for i in range(N):
            if i != j:
                self.stream[i].undo(j)


class Swarm:
    """The batch maths of N sensors in two batches of rows, and the oracle beside it."""

    def __init__(self, sc: Scenario, seed: int, loss: float) -> None:
        self.sc, self.rng, self.loss = sc, np.random.default_rng(seed), loss
        self.groups = [np.arange(0, 3), np.arange(3, N)]
        self.batches = [SensorRows(sc, g) for g in self.groups]
        self.oracle = Oracle(sc)
        self.exact = True  # bit for bit, until the first undo
        self.crashed: list[tuple[int, dict[str, float], dict[str, Any]]] = []
        self.q = self.rng.uniform(-1.5, 1.5, (N, 2))
        self.p = np.zeros((N, 2))
        self.params = FlockingParams.from_scenario(sc)
        for b in self.batches:
            for row in range(len(b)):
                b.start(row, 0)
        for s in self.oracle.stream:
            s.since = seq_of(0, 0)

    def where(self, i: int) -> tuple[SensorRows, int]:
        b = 0 if i < 3 else 1
        return self.batches[b], i - int(self.groups[b][0])

    def crash(self, j: int, tick: int) -> None:
        """j crashes and starts again from all its own readings (a checkpoint just taken);
        the others undo it. From the first undo on, the batch and the oracle add in different
        orders: equal to rounding, not to the bit."""
        batch, row = self.where(j)
        assert batch.stream is not None
        self.crashed.append((j, batch.stream.books(row), batch.stream.link_books(row)))
        own = batch.stream.own[row].copy()
        batch.reset(row)
        batch.stream.restore(row, own)
        batch.start(row, tick)
        for i in range(N):
            if i != j:
                b, r = self.where(i)
                b.undo(r, j)
        self.oracle.crash(j, tick)
        self.exact = False

    def same(self, got: Floats, want: Floats) -> bool:
        if self.exact:
            return bool(np.array_equal(got, want, equal_nan=True))
        scale = max(float(np.nanmax(np.abs(want), initial=0.0)), 1.0)
        return bool(np.allclose(got, want, rtol=1e-9, atol=1e-12 * scale, equal_nan=True))

    def heard(self) -> list[tuple[int, int]]:
        """This round's deliveries (receiver, sender): in range, and not lost."""
        pairs = []
        for i in range(N):
            for j in range(N):
                near = np.linalg.norm(self.q[i] - self.q[j]) <= self.sc.sensors.comm_range
                if i != j and near and self.rng.random() >= self.loss:
                    pairs.append((i, j))
        return pairs

    def pairs_for(self, b: int, heard: list[tuple[int, int]]) -> tuple[Ints, Ints]:
        """Batch b's (row, frame) pairs: frames are the senders' (one table of all)."""
        base = int(self.groups[b][0])
        mine = [(i - base, j) for i, j in heard if i in self.groups[b]]
        return (
            np.array([r for r, _ in mine], dtype=np.int64),
            np.array([j for _, j in mine], dtype=np.int64),
        )

    def tick(self, t: int) -> None:
        c, rng = self.sc.grid.n_cells, self.rng
        self.q = np.clip(self.q + rng.normal(0, 0.25, (N, 2)), -1.8, 1.8)
        self.p = rng.normal(0, 0.3, (N, 2))
        readings = []
        for _ in range(N):
            cells = np.sort(rng.choice(c, size=int(rng.integers(0, 6)), replace=False))
            k = len(cells)
            readings.append((cells.astype(np.int64), rng.normal(5, 3, k), rng.uniform(0.05, 2, k)))
        beacons = concat(
            [
                b.begin(
                    np.arange(len(g)), t, self.q[g], self.p[g], _readings([readings[i] for i in g])
                )
                for b, g in zip(self.batches, self.groups, strict=True)
            ]
        )
        self.oracle_begin(t, readings)
        heard = self.heard()
        plain = self.oracle_after_beacons(t, heard)
        frames = []
        for b, batch in enumerate(self.batches):
            rows = np.arange(len(batch), dtype=np.int64)
            u, first = batch.after_beacons(rows, beacons, *self.pairs_for(b, heard))
            frames.append(first)
            for row, i in enumerate(self.groups[b].tolist()):
                self.check_control(i, t, heard, u[row])
                tick_of = batch.ticks[row]
                assert tick_of.receivers is not None
                assert np.flatnonzero(tick_of.receivers[row]).tolist() == self.receivers[i]
        for round_ in range(1, ROUNDS + 1):
            table = concat(frames)
            self.check_frames(table, plain)
            heard = self.heard()
            frames = []
            for b, batch in enumerate(self.batches):
                rows = np.arange(len(batch), dtype=np.int64)
                got = batch.after_round(rows, table, *self.pairs_for(b, heard))
                if got is not None:
                    frames.append(got)
            plain = self.oracle_round(t, round_, heard, plain)
            self.check_mass()
        self.check_maps()

    # -- the oracle's side ---------------------------------------------------------------

    def oracle_begin(self, t: int, readings: list[tuple[Ints, Floats, Floats]]) -> None:
        o, sc = self.oracle, self.sc
        self.readings = readings
        for i, (cells, values, variances) in enumerate(readings):
            o.stream[i].inject(cells.tolist(), values.tolist(), variances.tolist())
        self.paper = [
            PlainPaper(cells.tolist(), values.tolist(), variances.tolist(), sc.c1w, sc.c2w)
            for cells, values, variances in readings
        ]

    def check_control(self, i: int, t: int, heard: list[tuple[int, int]], u: Floats) -> None:
        nbrs = sorted(j for r, j in heard if r == i)
        q_t, p_t = _leader(self.sc, t)
        pm = self.params
        gains = {
            k: getattr(pm, k)
            for k in ("eps", "h", "a", "b", "d_alpha", "r_alpha", "c1_alpha", "c2_alpha")
        } | {k: getattr(pm, k) for k in ("c1_t", "c2_t", "c1_mc", "c2_mc")}
        want = plain_control(
            self.q[i], self.p[i], [self.q[j] for j in nbrs], [self.p[j] for j in nbrs], q_t, p_t,
            gains,
        )  # fmt: skip
        assert np.allclose(u, want, rtol=1e-12, atol=1e-12), (t, i, u, want)

    def oracle_after_beacons(self, t: int, heard: list[tuple[int, int]]) -> list[PlainFrame]:
        o = self.oracle
        self.nbrs = [sorted(j for r, j in heard if r == i) for i in range(N)]
        self.receivers = []
        self.ratio = []
        for i in range(N):
            for j in self.nbrs[i]:
                o.links[i].beacon(t, j, self.q[j], self.p[j])
            self.receivers.append(o.links[i].receivers(t, self.q[i]))
            beacons = {j: self.variance_by_cell(j) for j in self.nbrs[i]}
            self.paper[i].begin(beacons)
            ratio = PlainRatio(self.sc.grid.n_cells, len(self.nbrs[i]))
            ratio.begin(*(a.tolist() for a in self.readings[i]))
            self.ratio.append(ratio)
        return self.oracle_send(t, 1)

    def variance_by_cell(self, j: int) -> dict[int, float]:
        """What j's beacon says: its cells' variances."""
        cells, _, variances = self.readings[j]
        return dict(zip(cells.tolist(), variances.tolist(), strict=True))

    def oracle_send(self, t: int, round_: int) -> list[PlainFrame]:
        self.sent_paper = [
            {k: (list(s), d) for k, s, d in zip(p.cells, p.state, p.degree(), strict=True)}
            for p in self.paper
        ]
        self.sent_ratio = [(r.state.copy(), len(self.nbrs[i])) for i, r in enumerate(self.ratio)]
        return [self.oracle.stream[i].send(t, round_, self.receivers[i]) for i in range(N)]

    def oracle_round(
        self, t: int, round_: int, heard: list[tuple[int, int]], frames: list[PlainFrame]
    ) -> list[PlainFrame]:
        o = self.oracle
        for i in range(N):
            got = sorted(j for r, j in heard if r == i)
            o.links[i].round_heard(t, got, self.receivers[i])
            o.stream[i].receive([frames[j] for j in got], t)
            near = [j for j in got if j in self.nbrs[i]]
            self.paper[i].step({j: self.sent_paper[j] for j in near})
            self.ratio[i].step([self.sent_ratio[j] for j in near])
        if round_ < ROUNDS:
            return self.oracle_send(t, round_ + 1)
        for i in range(N):
            cells = self.paper[i].cells
            for k, cell in enumerate(cells):
                x1, y1, x2, y2 = self.paper[i].state[k]
                for f, (e, w) in (("design1", (x1, y1)), ("design2", (x2, y2))):
                    o.fused[f"{f}.num"][i, cell] += w * e
                    o.fused[f"{f}.den"][i, cell] += w
            a, b = self.ratio[i].state[:, 0], self.ratio[i].state[:, 1]
            has = b > 0
            o.fused["ratio.num"][i, has] += b[has] * (a[has] / b[has])
            o.fused["ratio.den"][i, has] += b[has]
        return []

    # -- the comparisons ----------------------------------------------------------------------

    def check_frames(self, table: FrameTable, plain: list[PlainFrame]) -> None:
        """Every row's frame carries, on the cells it names, the oracle's running sums; and
        names the oracle's receivers with their links' epochs."""
        for k in range(len(table)):
            j = int(table.sender[k])
            cells = table.column("stream.cells").of(k).astype(np.int64)
            assert self.same(table.column("stream.sigma").of(k), plain[j].sigma[cells])
            to = table.column("stream.to").of(k).tolist()
            epochs = table.column("stream.to_link").of(k)[:, 0].tolist()
            assert dict(zip(to, epochs, strict=True)) == plain[j].to

    def check_mass(self) -> None:
        for i in range(N):
            batch, row = self.where(i)
            assert batch.stream is not None
            assert self.same(batch.stream.mass[row], self.oracle.stream[i].mass), i
            assert self.same(batch.stream.sigma[row], self.oracle.stream[i].sigma), i

    def check_maps(self) -> None:
        for i in range(N):
            batch, row = self.where(i)
            maps = batch.maps(row)
            for f in ("design1", "design2", "ratio"):
                num, den = self.oracle.fused[f"{f}.num"][i], self.oracle.fused[f"{f}.den"][i]
                want = np.full(len(num), np.nan)
                np.divide(num, den, out=want, where=den > 0)
                got, conf = maps[f"{f}-weighted"]
                assert np.allclose(got, want, rtol=1e-11, atol=1e-12, equal_nan=True), (f, i)
                assert np.allclose(conf, den, rtol=1e-11, atol=1e-12), (f, i)
            assert self.same(maps["stream"][0], self.oracle.stream[i].estimate())

    def books_error(self) -> float:
        books, links = {}, {}
        for i in range(N):
            batch, row = self.where(i)
            assert batch.stream is not None
            books[i], links[i] = batch.stream.books(row), batch.stream.link_books(row)
        return swarm_mass_error(books, links)


def _readings(got: list[tuple[Ints, Floats, Floats]]) -> Readings:
    at = np.zeros(len(got) + 1, dtype=np.int64)
    np.cumsum([len(c) for c, _, _ in got], out=at[1:])
    return Readings(
        at,
        np.concatenate([c for c, _, _ in got]).astype(np.int64),
        np.concatenate([v for _, v, _ in got]),
        np.concatenate([w for _, _, w in got]),
    )


def _leader(sc: Scenario, t: int) -> tuple[Floats, Floats]:
    from coopsense.agents.coverage import CoveragePath

    return CoveragePath(sc).leader(t)


@pytest.mark.parametrize("seed", range(6))
def test_the_batch_is_the_plain_sensor_under_loss_moving_links_and_crashes(seed: int) -> None:
    sc = scenario(tolerance=[0.0, 1e-3, 0.05][seed % 3])
    swarm = Swarm(sc, seed, loss=[0.0, 0.3][seed % 2])
    crashed = 0
    for t in range(30):
        if t in (12, 21):
            swarm.crash(int(swarm.rng.integers(N)), t)
            crashed += 1
        swarm.tick(t)
    assert crashed == 2
    # links came and went, and the books balance, the crashed incarnations' own readings lost
    # (and given back, restored), nothing stranded
    died = sum(b.stream.counts["links_died"].sum() for b in swarm.batches if b.stream is not None)
    assert died > 0
    books, links = {}, {}
    for i in range(N):
        batch, row = swarm.where(i)
        assert batch.stream is not None
        books[i], links[i] = batch.stream.books(row), batch.stream.link_books(row)
    assert swarm_mass_error(books, links, swarm.crashed) < 1e-9
    assert stranded_mass(books, links, swarm.crashed) == 0.0


def _step_round(
    batches: list[SensorRows], groups: list[Ints], table: FrameTable, heard: list[tuple[int, int]]
) -> FrameTable | None:
    """One round of both batches on the frames of `table` delivered as `heard`."""
    out = []
    for batch, g in zip(batches, groups, strict=True):
        base = int(g[0])
        mine = [(i - base, j) for i, j in heard if i in g]
        got = batch.after_round(
            np.arange(len(batch), dtype=np.int64), table,
            np.array([r for r, _ in mine], dtype=np.int64),
            np.array([j for _, j in mine], dtype=np.int64),
        )  # fmt: skip
        if got is not None:
            out.append(got)
    return concat(out) if out else None


def test_a_delivery_altered_for_one_sensor_changes_only_its_row_and_what_it_then_sends() -> None:
    """Two runs of the same swarm in two batches, alike but for one frame that sensor 1 (a
    row of the first batch) does not get in one round. From then on no one hears sensor 1 in
    either run, so nothing of it can reach another row through the radio: its row alone
    differs, in its batch and the other, for the rest of the mission, and so does its frame."""
    sc = scenario(tolerance=1e-3, maps="stream")
    groups = [np.arange(0, 3), np.arange(3, N)]
    runs = [[SensorRows(sc, g) for g in groups] for _ in range(2)]
    rng = np.random.default_rng(7)
    q = rng.uniform(-0.4, 0.4, (N, 2))  # all within range of all: every pair is heard
    everyone = [(i, j) for i in range(N) for j in range(N) if i != j]
    unheard = [(i, j) for i, j in everyone if j != 1]  # no one hears sensor 1
    checked = 0
    for t in range(6):
        readings = []
        for _ in range(N):
            cells = np.sort(rng.choice(40, size=4, replace=False)).astype(np.int64)
            readings.append((cells, rng.normal(5, 3, 4), rng.uniform(0.1, 2, 4)))
        tables = []
        for batches in runs:
            beacons = concat(
                [
                    b.begin(np.arange(len(g)), t, q[g], np.zeros((len(g), 2)),
                            _readings([readings[i] for i in g]))
                    for b, g in zip(batches, groups, strict=True)
                ]
            )  # fmt: skip
            firsts = []
            for b, g in zip(batches, groups, strict=True):
                base = int(g[0])
                mine = [(i - base, j) for i, j in everyone if i in g]
                _, first = b.after_beacons(
                    np.arange(len(b), dtype=np.int64), beacons,
                    np.array([r for r, _ in mine], dtype=np.int64),
                    np.array([j for _, j in mine], dtype=np.int64),
                )  # fmt: skip
                firsts.append(first)
            tables.append(concat(firsts))
        for round_ in range(1, ROUNDS + 1):
            after = (t, round_) > (3, 2)
            base_heard = unheard if after else everyone
            lose = (t, round_) == (3, 2)
            heard = [base_heard, [p for p in base_heard if not (lose and p == (1, 4))]]
            nxt = [_step_round(runs[k], groups, tables[k], heard[k]) for k in range(2)]
            rows_differ = [
                i for i in range(N) if not np.array_equal(_mass(runs[0], i), _mass(runs[1], i))
            ]
            if (t, round_) < (3, 2):
                assert rows_differ == []
            else:
                checked += 1
                assert rows_differ == [1], (t, round_, rows_differ)  # only the row that lost it
                if nxt[0] is not None and nxt[1] is not None:
                    differ = [k for k in range(N) if not _same_frame(nxt[0], nxt[1], k)]
                    assert differ == [1], (t, round_, differ)  # and only its frame
            tables = [x for x in nxt if x is not None] or tables
    assert checked == 2 * ROUNDS + 2  # the altered round, then every round after it


def _mass(batches: list[SensorRows], i: int) -> Floats:
    b = batches[0 if i < 3 else 1]
    assert b.stream is not None
    return np.asarray(b.stream.mass[i if i < 3 else i - 3], dtype=np.float64)


def _same_frame(a: FrameTable, b: FrameTable, k: int) -> bool:
    names = set(a.columns) | set(b.columns)
    return all(np.array_equal(a.column(n).of(k), b.column(n).of(k)) for n in names)
