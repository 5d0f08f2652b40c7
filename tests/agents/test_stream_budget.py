"""agents/stream_budget.py and the budgeted stream filter (DESIGN.md §3.7): a frame cut to
`frame_bytes` is never larger, measured on the wire; a cell left out goes in a later frame;
nothing is lost, over new links, lost frames and cut frames alike; and the swarm still
reaches the inverse-variance mean of its readings, computed here from the readings alone."""

from __future__ import annotations

import numpy as np
import pytest

from coopsense.agents.stream_books import stranded_mass, swarm_mass_error
from coopsense.agents.stream_budget import blocks_bytes, room
from coopsense.agents.stream_rows import epoch_of
from coopsense.protocol.frame_table import Column
from coopsense.protocol.frames import RoundFrame
from tests.agents.test_stream_rows import One, crash_books, exchange, in_flight

CELLS = 120


def readings(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], ...]:
    """Each sensor's readings: distinct cells, values, variances."""
    cells = [np.sort(rng.choice(CELLS, size=40, replace=False)) for _ in range(n)]
    values = [rng.normal(5.0, 2.0, size=40) for _ in range(n)]
    variances = [rng.uniform(0.5, 2.0, size=40) for _ in range(n)]
    return cells, values, variances


def weighted_mean(
    cells: list[np.ndarray], values: list[np.ndarray], var: list[np.ndarray]
) -> np.ndarray:
    """Per cell, sum(m / V) / sum(1 / V) over every reading (NaN where none): the answer."""
    y, z = np.zeros(CELLS), np.zeros(CELLS)
    for c, m, v in zip(cells, values, var, strict=True):
        np.add.at(y, c, m / v)
        np.add.at(z, c, 1.0 / v)
    out = np.full(CELLS, np.nan)
    np.divide(y, z, out=out, where=z > 0)
    return out


def budgeted_swarm(n: int, budget: int | None, seed: int) -> tuple[list[One], np.ndarray]:
    rng = np.random.default_rng(seed)
    sensors = [One(n, CELLS, i, frame_bytes=budget) for i in range(n)]
    cells, values, variances = readings(rng, n)
    for s, c, m, v in zip(sensors, cells, values, variances, strict=True):
        s.inject(c, m, v)
    return sensors, weighted_mean(cells, values, variances)


def stream_bytes(frame: RoundFrame) -> int:
    """The frame's size on the wire (it holds only the stream filter's blocks)."""
    return len(frame.encode())


@pytest.mark.parametrize("budget", [256, 700])
def test_a_budgeted_frame_is_never_larger_than_its_budget_on_the_wire(budget: int) -> None:
    rng = np.random.default_rng(budget)
    sensors, _ = budgeted_swarm(6, budget, seed=budget)
    cut = 0
    for r in range(300):
        tick, round_ = r // 5, r % 5 + 1
        links = {i: [j for j in range(6) if j != i and rng.random() < 0.6] for i in range(6)}
        lost = {(i, j) for i in range(6) for j in range(6) if rng.random() < 0.2}
        over = [int(s.rows.counts["over_budget"][0]) for s in sensors]
        frames = exchange(sensors, tick, round_, links, lost)
        for s, f in zip(sensors, frames.values(), strict=True):
            said_over = int(s.rows.counts["over_budget"][0]) - over[s.me]
            if stream_bytes(f) > budget:  # counted, and over by what cannot be cut and
                assert said_over == 1  # at most the one cell every frame carries
                assert len(f.get("stream.cells")) <= 1
            else:
                assert said_over == 0
            cut += len(f.get("stream.upto"))
    assert cut > 100  # the budget was what shaped the frames


def test_a_cell_left_out_goes_in_a_later_frame_oldest_change_first() -> None:
    a, b = One(2, CELLS, 0, frame_bytes=600), One(2, CELLS, 1, frame_bytes=600)
    a.inject(np.arange(CELLS), np.ones(CELLS), np.ones(CELLS))
    links = {0: [1], 1: [0]}
    carried: list[int] = []
    for r in range(1, 40):
        frames = exchange([a, b], 0, r, links)
        carried += frames[0].get("stream.cells").tolist()
        if r == 1:  # a pushed every cell at once: the frame is cut, the lowest cells first
            first = frames[0].get("stream.cells").tolist()
            assert 0 < len(first) < CELLS
            assert first == list(range(len(first)))
            assert len(frames[0].get("stream.upto")) == 1
    assert set(carried) == set(range(CELLS))  # every cell went, in time
    held = a.mass[:, 1].sum() + b.mass[:, 1].sum()
    assert abs(held + in_flight([a, b]) - CELLS) < 1e-9  # each reading's 1 / V is 1


def reached(sensors: list[One], answer: np.ndarray) -> bool:
    """Every sensor's estimate is the answer to 1e-9 on every cell someone measured."""
    seen = ~np.isnan(answer)
    return all(np.allclose(s.estimate()[0][seen], answer[seen], rtol=1e-9, atol=0) for s in sensors)


@pytest.mark.parametrize(("budget", "seed"), [(400, 1), (1200, 2)])
def test_cut_frames_lose_nothing_over_changing_links_and_loss_and_reach_the_mean(
    budget: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    sensors, answer = budgeted_swarm(n, budget, seed)
    ring = {i: [(i - 1) % n, (i + 1) % n] for i in range(n)}
    r, cut = 0, 0
    for _ in range(300):  # links come and go, frames are lost: the books stay exact
        links = {i: [j for j in range(n) if j != i and rng.random() < 0.5] for i in range(n)}
        lost = {(i, j) for i in range(n) for j in range(n) if rng.random() < 0.3}
        frames = exchange(sensors, r // 5, r % 5 + 1, links, lost)
        cut += sum(len(f.get("stream.upto")) for f in frames.values())
        in_flight(sensors)  # asserts the books balance to 1e-12
        r += 1
    assert cut > 100
    for _ in range(100):  # then a steady ring, no loss: what is in flight arrives
        for _ in range(100):
            exchange(sensors, r // 5, r % 5 + 1, ring)
            r += 1
        if reached(sensors, answer):
            break
    assert reached(sensors, answer), f"not the mean after {r} rounds"
    in_flight(sensors)  # and the books still balance


def test_the_books_balance_with_cut_frames_loss_and_a_crash_restarted_from_a_checkpoint() -> None:
    rng = np.random.default_rng(7)
    n, budget = 5, 400
    sensors, _ = budgeted_swarm(n, budget, seed=7)
    crashed = []
    cut = 0
    for r in range(400):
        tick = r // 5
        if r == 150:  # sensor 3 crashes a round after its checkpoint; it restarts from it
            checkpoint = sensors[3].rows.own[0].copy()
        if r == 151:
            crashed.append(crash_books(sensors[3]))
            reborn = One(n, CELLS, 3, frame_bytes=budget)
            reborn.since = epoch_of(tick, 0)
            reborn.restore(checkpoint)
            for s in sensors:
                if s.me != 3:
                    s.undo(3)
            sensors[3] = reborn
        links = {i: [j for j in range(n) if j != i and rng.random() < 0.6] for i in range(n)}
        lost = {(i, j) for i in range(n) for j in range(n) if rng.random() < 0.25}
        frames = exchange(sensors, tick, r % 5 + 1, links, lost)
        cut += sum(len(f.get("stream.upto")) for f in frames.values())
    books = {s.me: s.books() for s in sensors}
    links_books = {s.me: s.link_books() for s in sensors}
    assert cut > 100
    assert swarm_mass_error(books, links_books, crashed) < 1e-12
    # it read nothing after its checkpoint: all the crash took came back
    assert swarm_mass_error(books, links_books) < 1e-12
    assert stranded_mass(books, links_books, crashed) == 0.0  # undone: nothing left on links


def test_room_counts_the_fixed_blocks_and_the_cut_reserve() -> None:
    to = Column(np.arange(3), np.array([0, 3]))
    link = Column(np.zeros((3, 2), dtype=np.int64), np.array([0, 3]))
    fixed = blocks_bytes({"stream.to": to, "stream.to_link": link}, 1)
    # to: 8 + 16 (12 bytes padded), to_link: 8 + 48
    assert fixed.tolist() == [24 + 56]
    # the header 24; the cut blocks' reserve: cells' and sigma's entries (16) and padding (4),
    # upto's entry and row (16)
    assert room(1000, fixed, np.array([0])).tolist() == [1000 - 24 - 80 - 36]
    # baselines owed to 2 receivers: base_to's and base_sizes' entries, padding and rows,
    # base_cells' and base's entries and padding
    owed = room(1000, np.array([0]), np.array([2]))
    assert owed.tolist() == [1000 - 24 - 36 - 2 * (8 + 4) - 2 * 8 - 2 * 8 - 4]
