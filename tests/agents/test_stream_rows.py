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
        self, n: int, cells: int, me: int, tolerance: float = 0.0, frame_bytes: int | None = None
    ) -> None:
        self.me, self.n_cells = me, cells
        self.rows = StreamRows(
            n, cells, np.array([me]), tolerance=tolerance, refresh=10**6, frame_bytes=frame_bytes
        )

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

    def forget(self, j: int) -> None:
        self.rows.forget(0, j)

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


def test_the_books_balance_over_a_crash_and_a_restart_once_the_crashed_mass_counts_lost() -> None:
    sensors = swarm(3)
    all_to_all = {0: [1, 2], 1: [0, 2], 2: [0, 1]}
    exchange(sensors, 0, 1, all_to_all)
    exchange(sensors, 0, 2, all_to_all, lost={(0, 2), (2, 1)})  # mass in flight both ways
    exchange(sensors, 1, 1, {0: [1], 1: [0, 2], 2: [0, 1]})  # 0 drops 2: a link closing
    assert sensors[0].closing
    assert sensors[2].closed  # 2 reports it ... and crashes before 0 hears the report
    crashed = [crash_books(sensors[2])]
    held = crashed[0][1]["held_z"]
    # the swarm goes on for a while naming 2, which hears nothing: its mass is gone
    alive = sensors[:2]
    for r in (2, 3):
        exchange(alive, 1, r, {0: [1], 1: [0, 2]})
    # 2 restarts as a new incarnation, first tick 2: it takes no link born before
    reborn = One(3, 2, 2)
    reborn.since = epoch_of(2, 0)
    reborn.inject(np.array([0]), np.array([14.0]), np.array([1.5]))
    # 0 hears the new incarnation (its beacon, say) and forgets every link with the old one,
    # before it credits anything of the new one's (as a node does); 1 has not heard it yet
    # and still names it, on the old incarnation's link
    alive[0].forget(2)
    assert not alive[0].closing  # no taking back from the new one what the old one held
    exchange([*alive, reborn], 2, 1, {0: [1], 1: [0, 2], 2: [0]}, lost={(2, 1)})
    assert 1 not in reborn.into  # not taken: the link is the old incarnation's
    assert 2 in alive[0].into
    alive[1].forget(2)
    sensors = [*alive, reborn]
    for r in range(40):
        exchange(sensors, 3 + r // 5, r % 5 + 1, all_to_all)
    books = {s.me: s.books() for s in sensors}
    links = {s.me: s.link_books() for s in sensors}
    assert swarm_mass_error(books, links, crashed) < 1e-12
    assert swarm_mass_error(books, links) > 1e-3  # without the crash, a hole in the books
    injected = sum(b["injected_z"] for b in books.values()) + crashed[0][1]["injected_z"]
    assert np.isclose(lost_mass(books, crashed), held / injected)
    assert 0 < lost_mass(books, crashed) < 1
    # what was in flight with the old incarnation was stranded when its links were forgotten
    assert 0 < stranded_mass(books, links, crashed) < 1
    assert stranded_mass({}, {s.me: s.link_books() for s in swarm(3)}) == 0.0


def crash_and_restart(
    sensors: list[One], k: int, tick: int, mass: np.ndarray | None
) -> tuple[list[One], tuple[int, dict[str, float], dict[str, Any]]]:
    """Sensor k crashes; a new incarnation starts at `tick`, from `mass` if given; the others
    forget their links with the old one, as a node does on hearing the new incarnation."""
    crashed = crash_books(sensors[k])
    reborn = One(len(sensors), sensors[k].n_cells, k)
    reborn.since = epoch_of(tick, 0)
    if mass is not None:
        reborn.restore(mass)
    for s in sensors:
        if s.me != k:
            s.forget(k)
    return [reborn if s.me == k else s for s in sensors], crashed


def test_a_restart_from_a_checkpointed_mass_balances_the_books_counted_as_put_in() -> None:
    sensors = swarm(3)
    all_to_all = {0: [1, 2], 1: [0, 2], 2: [0, 1]}
    for r in range(1, 4):
        exchange(sensors, 0, r, all_to_all, lost={(0, 2)} if r == 2 else set())
    checkpoint = sensors[2].mass.copy()
    exchange(sensors, 0, 4, all_to_all)  # the crash comes a round after the checkpoint
    sensors, crash = crash_and_restart(sensors, 2, 1, checkpoint)
    crashed = [crash]
    for r in range(30):
        exchange(sensors, 1 + r // 5, r % 5 + 1, all_to_all)
    books = {s.me: s.books() for s in sensors}
    links = {s.me: s.link_books() for s in sensors}
    assert swarm_mass_error(books, links, crashed) < 1e-12
    books[2]["restored_z"] = 0.0
    assert swarm_mass_error(books, links, crashed) > 1e-3  # the restored mass is in the books
    put_in = 1 / 0.5 + 1 / 1.5 + 1 / 2.5 + checkpoint[:, 1].sum()  # readings, then restored
    assert np.isclose(
        restored_mass({s.me: s.books() for s in sensors}, crashed), checkpoint[:, 1].sum() / put_in
    )


def test_restarts_from_checkpoints_keep_the_information_that_lost_restarts_compound() -> None:
    """Near consensus, every crash without a restored mass takes 1/N of every cell's
    information; with the mass of a checkpoint taken at consensus, none, and the map stays."""
    n, crashes = 4, 6
    links = {i: [j for j in range(n) if j != i] for i in range(n)}
    start = total(swarm(n))  # what the readings put in
    expected = start[0, 0] / start[0, 1]
    held: dict[bool, float] = {}
    for restored in (False, True):
        sensors = swarm(n)
        for r in range(200):
            exchange(sensors, r // 5, r % 5 + 1, links)
        for c in range(crashes):
            k, tick = c % n, 40 + 10 * c
            mass = sensors[k].mass.copy() if restored else None
            sensors, _ = crash_and_restart(sensors, k, tick, mass)
            for r in range(50):
                exchange(sensors, tick + r // 5, r % 5 + 1, links)
        held[restored] = float(total(sensors)[0, 1] / start[0, 1])
        for s in sensors:
            assert np.isclose(s.estimate()[0][0], expected, rtol=1e-9)
    assert np.isclose(held[False], (1 - 1 / n) ** crashes, rtol=1e-6)
    assert np.isclose(held[True], 1.0, rtol=1e-6)
