"""agents/stream_rows.py, sensor by sensor, by hand: nothing lost, nothing counted twice, and
frames that carry only what their receivers do not hold yet. Each sensor here is a batch of
one row (`One`); the batch of many is held to the plain oracle in test_sensor_rows.py."""

from __future__ import annotations

from typing import Any

import numpy as np

from coopsense.agents.stream_books import (
    lost_mass,
    restored_mass,
    stranded_mass,
    swarm_mass_error,
)
from coopsense.agents.stream_rows import StreamRows, epoch_of
from coopsense.protocol.frame_table import FrameTable
from coopsense.protocol.frames import RoundFrame

ROW = np.zeros(1, dtype=np.int64)


class One:
    """One sensor's filter: a batch of one row, seen as a sensor."""

    def __init__(
        self,
        n: int,
        cells: int,
        me: int,
        tolerance: float = 0.0,
        frame_bytes: int | None = None,
        min_z: float = 0.0,
    ) -> None:
        self.me, self.n_cells = me, cells
        self.rows = StreamRows(
            n, cells, np.array([me]), tolerance=tolerance, refresh=10**6,
            frame_bytes=frame_bytes, min_z=min_z,
        )  # fmt: skip

    @property
    def mass(self) -> np.ndarray:
        return np.asarray(self.rows.mass[0], dtype=np.float64)

    @property
    def sigma(self) -> np.ndarray:
        return np.asarray(self.rows.sigma[0], dtype=np.float64)

    @property
    def reclaimed(self) -> np.ndarray:
        return np.asarray(self.rows.reclaimed[0], dtype=np.float64)

    @property
    def into(self) -> dict[int, int]:
        """sender -> the epoch of its link into me."""
        slots = self.rows.in_slot[0]
        return {j: int(self.rows.ins.epoch[s]) for j, s in enumerate(slots.tolist()) if s >= 0}

    @property
    def closing(self) -> dict[int, Any]:
        return self.rows.dead[0].closing

    @property
    def closed(self) -> dict[tuple[int, int], Any]:
        return self.rows.dead[0].closed

    @property
    def since(self) -> int:
        return int(self.rows.since[0])

    @since.setter
    def since(self, seq: int) -> None:
        self.rows.since[0] = seq

    def inject(self, cells: np.ndarray, values: np.ndarray, variances: np.ndarray) -> None:
        self.rows.inject(np.zeros(len(cells), dtype=np.int64), cells, values, variances)

    def restore(self, mass: np.ndarray) -> None:
        self.rows.restore(0, mass)

    def undo(self, j: int) -> None:
        self.rows.undo(0, j)

    def reborn(self) -> None:
        self.rows.reborn(0)

    def send(self, tick: int, round_: int, receivers: list[int]) -> RoundFrame:
        to = np.zeros((1, self.rows.n), dtype=bool)
        to[0, receivers] = True
        columns = self.rows.send(ROW, tick, round_, to)
        blocks = {k: c.of(0) for k, c in columns.items() if len(c.of(0))}
        return RoundFrame(self.me, tick, blocks, round_=round_)

    def receive(self, frames: list[RoundFrame], tick: int) -> None:
        if frames:
            table = FrameTable.of_frames(frames, RoundFrame.LAYOUT)
            k = np.arange(len(frames), dtype=np.int64)
            self.rows.receive(table, np.zeros(len(frames), dtype=np.int64), k, tick)

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        est, conf = self.rows.estimate(ROW)
        return est[0], conf[0]

    def books(self) -> dict[str, float]:
        return self.rows.books(0)

    def link_books(self) -> dict[str, Any]:
        return self.rows.link_books(0)


def swarm(n: int = 3, cells: int = 2, tolerance: float = 0.0) -> list[One]:
    sensors = [One(n, cells, i, tolerance=tolerance) for i in range(n)]
    for i, s in enumerate(sensors):
        s.inject(np.array([0]), np.array([10.0 + i]), np.array([0.5 + i]))
    return sensors


def total(sensors: list[One]) -> np.ndarray:
    return np.asarray(np.sum([s.mass for s in sensors], axis=0), dtype=np.float64)


def exchange(
    sensors: list[One],
    tick: int,
    round_: int,
    links: dict[int, list[int]],
    lost: set[tuple[int, int]] = frozenset(),  # type: ignore[assignment]
) -> dict[int, RoundFrame]:
    """Every sensor sends to its `links`; all hear all (in range), but for the `lost` pairs."""
    frames = {s.me: s.send(tick, round_, links.get(s.me, [])) for s in sensors}
    for s in sensors:
        heard = [f for j, f in sorted(frames.items()) if j != s.me and (j, s.me) not in lost]
        s.receive(heard, tick)
    return frames


def in_flight(sensors: list[One]) -> float:
    """What the links carry (z), from both ends' books: held + in flight = injected."""
    books = {s.me: s.books() for s in sensors}
    links = {s.me: s.link_books() for s in sensors}
    held = sum(b["held_z"] for b in books.values())
    injected = sum(b["injected_z"] for b in books.values())
    assert swarm_mass_error(books, links) < 1e-12
    return injected - held


def test_a_connected_swarm_conserves_mass_and_reaches_the_weighted_mean() -> None:
    sensors = swarm()
    start = total(sensors)
    links = {0: [1], 1: [0, 2], 2: [1]}
    for r in range(400):
        exchange(sensors, r // 5, r % 5 + 1, links)
        assert np.allclose(total(sensors), start, rtol=1e-12)
    expected = start[0, 0] / start[0, 1]
    for s in sensors:
        assert np.isclose(s.estimate()[0][0], expected, rtol=1e-10)
    assert np.isnan(sensors[0].estimate()[0][1])  # no one measured cell 1


def test_a_lost_frame_loses_nothing_the_next_one_carries_the_difference() -> None:
    a, b = swarm(2)
    start = total([a, b])
    links = {0: [1], 1: [0]}
    exchange([a, b], 0, 1, links)
    exchange([a, b], 0, 2, links, lost={(0, 1)})  # a's frame to b is lost
    assert in_flight([a, b]) > 0
    assert np.isclose(total([a, b])[:, 1].sum() + in_flight([a, b]), start[:, 1].sum())
    exchange([a, b], 0, 3, links)  # the next frame credits both shares at once
    assert np.allclose(total([a, b]), start, rtol=1e-12)


def test_frames_carry_only_the_cells_changed_since_their_receivers_hold_them() -> None:
    sensors = swarm(2, cells=6)
    links = {0: [1], 1: [0]}
    for r in (1, 2, 3):
        exchange(sensors, 0, r, links)
    # cell 0 is the only one with mass: it is all a frame ever carries
    quiet = exchange(sensors, 0, 4, links)
    assert quiet[0].get("stream.cells").tolist() == [0]
    sensors[0].inject(np.array([4]), np.array([2.0]), np.array([0.5]))
    news = exchange(sensors, 0, 5, links)
    assert news[0].get("stream.cells").tolist() == [0, 4]
    # b's next frame says it holds a's sums up to that frame: a carries nothing stale. The
    # sync key of a whole frame of seq s is s * (C + 1) + C (DESIGN.md §3.7): 4 * 7 + 6
    assert news[1].get("stream.from_link").tolist() == [[4 + 0 * 1024, 1, 4 * 7 + 6]]


def test_a_receiver_that_lost_frames_gets_everything_changed_since_it_last_held_all() -> None:
    sensors = swarm(2, cells=6)
    links = {0: [1], 1: [0]}
    exchange(sensors, 0, 1, links)
    exchange(sensors, 0, 2, links)
    for r, cell in ((3, 2), (4, 3), (5, 5)):  # a learns of a new cell each round, b hears none
        sensors[0].inject(np.array([cell]), np.array([1.0]), np.array([1.0]))
        exchange(sensors, 0, r, links, lost={(0, 1)})
    back = exchange(sensors, 1, 1, links)
    assert back[0].get("stream.cells").tolist() == [0, 2, 3, 5]
    assert np.isclose(in_flight(sensors), 0.0, atol=1e-12)


def test_a_new_links_baselines_come_only_for_cells_changed_since_its_birth() -> None:
    sensors = swarm(3, cells=6)
    sensors[0].inject(np.array([1, 2]), np.array([1.0, 1.0]), np.array([1.0, 1.0]))
    for r in (1, 2, 3):
        exchange(sensors, 0, r, {0: [1], 1: [0]})
    # sensor 2 joins a's receivers; a's sums on cells 0-2 came before, only pushes after count
    sensors[0].inject(np.array([4]), np.array([3.0]), np.array([1.0]))
    first = exchange(sensors, 0, 4, {0: [1, 2], 1: [0]})[0]
    # for 1, the new cell only (it holds the rest); for 2, every cell a pushed since its birth
    assert first.get("stream.base_to").tolist() == [1, 2]
    assert first.get("stream.base_sizes").tolist() == [1, 4]
    assert first.get("stream.base_cells").tolist() == [4, 0, 1, 2, 4]
    held = exchange(sensors, 0, 5, {0: [1, 2], 1: [0], 2: [0]})[0]
    assert held.get("stream.base_to").tolist() == [1, 2]  # their frames of round 4: not yet
    settled = exchange(sensors, 1, 1, {0: [1, 2], 1: [0], 2: [0]})[0]
    assert "stream.base_to" not in settled.blocks  # both hold a's sums: no baseline any more
    assert np.isclose(in_flight(sensors), 0.0, atol=1e-12)


def test_a_dead_links_rest_goes_back_to_its_sender_once_and_a_reborn_one_starts_afresh() -> None:
    a, b = swarm(2)
    start = total([a, b])
    exchange([a, b], 0, 1, {0: [1], 1: [0]})
    exchange([a, b], 0, 2, {0: [1], 1: [0]}, lost={(0, 1)})
    stranded = in_flight([a, b])
    assert stranded > 0
    exchange([a, b], 1, 1, {1: [0]})  # a no longer sends to b: its frame does not name b
    assert 0 not in b.into
    assert list(b.closed) == [(0, 1)]  # b reports the link's final rho ...
    assert np.isclose(in_flight([a, b]), stranded)
    exchange([a, b], 1, 2, {1: [0]})  # ... a hears the report and takes the rest back
    assert not a.closing
    assert np.isclose(a.reclaimed[1], stranded)
    assert np.allclose(total([a, b]), start, rtol=1e-12)
    exchange([a, b], 1, 3, {1: [0]})  # a's acknowledgement ends b's report
    assert not b.closed
    exchange([a, b], 1, 4, {1: [0]})
    assert np.isclose(a.reclaimed[1], stranded)  # taken back once, not twice
    exchange([a, b], 2, 1, {0: [1], 1: [0]})  # reborn: a fresh epoch and baseline
    assert b.into[0] != 1
    assert np.allclose(total([a, b]), start, rtol=1e-12)


def test_a_link_whose_receiver_never_heard_it_goes_back_whole() -> None:
    a, b = swarm(2)
    start = total([a, b])
    for r in (1, 2, 3):  # a sends to b, and b hears none of it
        exchange([a, b], 0, r, {0: [1]}, lost={(0, 1)})
    assert 0 not in b.into
    exchange([a, b], 1, 1, {})  # a drops the link; b now hears a's frames again
    assert a.closing
    assert not b.closed
    assert not np.allclose(total([a, b]), start)
    exchange([a, b], 1, 2, {})  # b's frame shows it took a's frames past the close
    assert not a.closing
    assert np.allclose(total([a, b]), start, rtol=1e-12)


def test_a_held_cell_keeps_its_mass_and_the_ratio_stays_unbiased() -> None:
    """With a tolerance, a converged cell is not pushed: its mass stays, its sigma still."""
    sensors = swarm(2, cells=2, tolerance=1e-3)
    links = {0: [1], 1: [0]}
    for r in range(60):
        exchange(sensors, r // 5, r % 5 + 1, links)
    before = [s.sigma.copy() for s in sensors]
    exchange(sensors, 12, 1, links)
    assert all(np.array_equal(s.sigma, b) for s, b in zip(sensors, before, strict=True))
    start = total(swarm(2, cells=2))
    assert np.allclose(total(sensors), start, rtol=1e-12)
    expected = start[0, 0] / start[0, 1]
    for s in sensors:
        assert abs(s.estimate()[0][0] - expected) <= 1e-3 * 2.0


def crash_books(s: One) -> tuple[int, dict[str, float], dict[str, Any]]:
    return (s.me, s.books(), s.link_books())


def own(i: int, cells: int = 2) -> np.ndarray:
    """What `swarm` had sensor i read, as (m / V, 1 / V) per cell: from the readings, not the
    filter."""
    out = np.zeros((cells, 2))
    out[0] = ((10.0 + i) / (0.5 + i), 1.0 / (0.5 + i))
    return out


def everyone(ids: list[int]) -> dict[int, list[int]]:
    return {i: [j for j in ids if j != i] for i in ids}


def books_of(sensors: list[One]) -> tuple[dict[int, dict[str, float]], dict[int, Any]]:
    return {s.me: s.books() for s in sensors}, {s.me: s.link_books() for s in sensors}


def test_a_crash_undone_by_every_survivor_leaves_them_their_own_readings_and_nothing_else() -> None:
    sensors = swarm(4)
    exchange(sensors, 0, 1, everyone([0, 1, 2, 3]))
    exchange(sensors, 0, 2, everyone([0, 1, 2, 3]), lost={(0, 3), (3, 1)})  # in flight both ways
    exchange(sensors, 1, 1, {**everyone([0, 1, 2, 3]), 0: [1, 2]})  # 0 drops 3: a link closing
    assert sensors[0].closing
    crashed = [crash_books(sensors[3])]
    survivors = sensors[:3]
    exchange(survivors, 1, 2, {**everyone([0, 1, 2]), 1: [0, 2, 3], 2: [0, 1, 3]})  # pushed 3 still
    books, links = books_of(survivors)
    assert swarm_mass_error(books, links, crashed) < 1e-12  # what is on links with 3: stranded
    assert abs(stranded_mass(books, links, crashed)) > 0.01  # signed: they sent 3 more
    for s in survivors:  # each learns that 3 is gone
        s.undo(3)
    for r in range(30):
        exchange(survivors, 2 + r // 5, r % 5 + 1, everyone([0, 1, 2]))
    readings = own(0) + own(1) + own(2)
    assert np.allclose(total(survivors), readings, rtol=1e-12, atol=0)
    books, links = books_of(survivors)
    assert swarm_mass_error(books, links, crashed) < 1e-12
    assert stranded_mass(books, links, crashed) == 0.0
    taken = readings[:, 1].sum() + own(3)[:, 1].sum()
    assert np.isclose(lost_mass(books, crashed), own(3)[0, 1] / taken)  # all it took: its own
    for s in survivors:
        assert np.isclose(s.estimate()[0][0], readings[0, 0] / readings[0, 1], rtol=1e-9)


def test_a_restart_restores_its_own_readings_and_the_crash_takes_only_the_unsaved_ones() -> None:
    sensors = swarm(3)
    for r in range(1, 4):
        exchange(sensors, 0, r, everyone([0, 1, 2]), lost={(0, 2)} if r == 2 else set())
    checkpoint = sensors[2].rows.own[0].copy()
    assert np.array_equal(checkpoint, own(2))  # its own readings, not the mass it holds
    sensors[2].inject(np.array([1]), np.array([7.0]), np.array([0.25]))  # read after: unsaved
    exchange(sensors, 0, 4, everyone([0, 1, 2]))
    crashed = [crash_books(sensors[2])]
    reborn = One(3, 2, 2)
    reborn.since = epoch_of(1, 0)
    reborn.restore(checkpoint)
    for s in sensors[:2]:
        s.undo(2)
    sensors = [sensors[0], sensors[1], reborn]
    for r in range(30):
        exchange(sensors, 1 + r // 5, r % 5 + 1, everyone([0, 1, 2]))
    assert np.allclose(total(sensors), own(0) + own(1) + own(2), rtol=1e-12, atol=0)
    books, links = books_of(sensors)
    assert swarm_mass_error(books, links, crashed) < 1e-12
    books[2]["restored_z"] = 0.0
    assert swarm_mass_error(books, links, crashed) > 1e-3  # the restored readings count
    put_in = 1 / 0.5 + 1 / 1.5 + 1 / 2.5 + 4.0 + 1 / 2.5  # readings, then restored
    books, _ = books_of(sensors)
    assert np.isclose(restored_mass(books, crashed), (1 / 2.5) / put_in)
    assert np.isclose(lost_mass(books, crashed), (1 / 2.5 + 4.0) / put_in)  # net: the unsaved 4


def test_crashes_take_only_the_crashed_sensors_own_readings_and_do_not_compound() -> None:
    """Without undos, near consensus every crash took 1/N of every cell's information, so k
    crashes left (1 - 1/N)^k; now a crash takes its own readings only: none again once gone,
    and nothing at all with its checkpoint restored."""
    n = 4
    for restored in (False, True):
        sensors = swarm(n)
        for r in range(200):
            exchange(sensors, r // 5, r % 5 + 1, everyone(list(range(n))))
        for c in range(6):
            k, tick = c % 2, 40 + 10 * c
            reborn = One(n, 2, k)
            reborn.since = epoch_of(tick, 0)
            if restored:
                reborn.restore(sensors[k].rows.own[0].copy())
            sensors[k] = reborn
            for s in sensors:
                if s.me != k:
                    s.undo(k)
            for r in range(50):
                exchange(sensors, tick + r // 5, r % 5 + 1, everyone(list(range(n))))
        kept = own(0) + own(1) + own(2) + own(3) if restored else own(2) + own(3)
        assert np.allclose(total(sensors), kept, rtol=1e-12, atol=0)
        for s in sensors:  # y / z of what is left: the mean of the readings kept
            assert np.isclose(s.estimate()[0][0], kept[0, 0] / kept[0, 1], rtol=1e-9)


def test_a_false_departure_creates_and_destroys_nothing() -> None:
    """2 pauses: 0 declares it gone and undoes it, 1 does not notice; 2 goes on as a new
    incarnation from its own readings, and 1 undoes the old one on hearing the new."""
    sensors = swarm(3)
    for r in range(1, 8):
        lost = {(1, 2)} if r == 3 else set()
        exchange(sensors, r // 5, r % 5 + 1, everyone([0, 1, 2]), lost)
    sensors[0].undo(2)
    sensors[2].reborn()
    assert np.array_equal(sensors[2].mass, own(2))
    sensors[2].since = epoch_of(2, 0)
    exchange(sensors[:2], 1, 3, {0: [1], 1: [0, 2]})  # 1 still pushes 2 on the old link
    sensors[1].undo(2)  # it hears the new incarnation, before it takes any of its frames
    for r in range(30):
        exchange(sensors, 2 + r // 5, r % 5 + 1, everyone([0, 1, 2]))
    readings = own(0) + own(1) + own(2)
    assert np.allclose(total(sensors), readings, rtol=1e-12, atol=0)
    books, links = books_of(sensors)
    assert swarm_mass_error(books, links) < 1e-12


def test_an_undo_can_leave_z_below_zero_where_the_estimate_stays_the_one_last_pushed() -> None:
    """0 - 1 - 2 in a line, only 0 reads cell 1: 1 hands 2 some of what it credited from 0;
    when 0 goes, 1 gives all of it back, so it holds less than nothing there, and 2 as much
    above. Their sum is nothing, as it should be; each shows a value it once had."""
    sensors = [One(3, 2, i, min_z=1e-6) for i in range(3)]
    for i, s in enumerate(sensors):
        s.inject(np.array([0]), np.array([1.0 + i]), np.array([1.0]))
    sensors[0].inject(np.array([1]), np.array([5.0]), np.array([1.0]))
    line = {0: [1], 1: [0, 2], 2: [1]}
    for r in range(1, 6):
        exchange(sensors, 0, r, line)
    survivors = sensors[1:]
    survivors[0].undo(0)
    z = survivors[0].mass[1, 1]
    assert z < 0
    assert survivors[0].estimate()[0][1] == survivors[0].rows.last_pushed[0, 1] == 5.0
    assert np.isclose(survivors[1].estimate()[0][1], 5.0)
    sigma = survivors[0].sigma[1].copy()
    exchange(survivors, 1, 1, {1: [2], 2: [1]})
    assert np.array_equal(survivors[0].sigma[1], sigma)  # nothing pushed where z < 0
    for r in range(2, 400):
        exchange(survivors, r // 5, r % 5 + 1, {1: [2], 2: [1]})
    assert np.allclose(total(survivors)[1], 0.0, atol=1e-12)
    assert np.allclose(total(survivors)[0], [2.0 + 3.0, 2.0], rtol=1e-12)  # their own readings
    for s in survivors:
        assert abs(s.mass[1, 1]) < 1e-6
        assert s.estimate()[0][1] == s.rows.last_pushed[0, 1]  # held: too little left to mean
        assert np.isclose(s.estimate()[0][1], 5.0)  # anything; a value it had
        assert np.isclose(s.estimate()[0][0], 2.5)
