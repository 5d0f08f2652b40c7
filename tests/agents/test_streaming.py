"""The running-sums filter, sensor by sensor, by hand: nothing lost, nothing counted twice."""

import numpy as np

from agents.streaming import RunningSumSensor, StreamFrame


def swarm(n: int = 3, cells: int = 2) -> list[RunningSumSensor]:
    sensors = [RunningSumSensor(cells) for _ in range(n)]
    for i, s in enumerate(sensors):
        s.inject(np.array([0]), np.array([10.0 + i]), np.array([0.5 + i]))
    return sensors


def total(sensors: list[RunningSumSensor]) -> np.ndarray:
    return np.asarray(np.sum([s.mass for s in sensors], axis=0), dtype=np.float64)


def exchange(
    sensors: list[RunningSumSensor],
    tick: int,
    round_: int,
    links: dict[int, list[int]],
    lost: set[tuple[int, int]] = frozenset(),  # type: ignore[assignment]
) -> dict[int, StreamFrame]:
    frames = {
        j: s.send(tick, round_, np.array(links.get(j, []), dtype=np.int64))
        for j, s in enumerate(sensors)
    }
    for i, s in enumerate(sensors):
        # all are in radio range of each other; `links` says whom each one sends to
        heard = {j: f for j, f in frames.items() if j != i and (j, i) not in lost}
        s.receive(i, heard, tick)
    return frames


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
    in_flight = a.sigma - b.into[0].rho
    assert np.allclose(total([a, b]) + in_flight, start)
    exchange([a, b], 0, 3, links)  # the next frame credits both shares at once
    assert np.allclose(total([a, b]), start, rtol=1e-12)


def test_baselines_travel_until_acknowledged() -> None:
    a, b = swarm(2)
    links = {0: [1], 1: [0]}
    first = exchange([a, b], 0, 1, links)
    assert first[0].baseline_of.tolist() == [1]
    second = exchange([a, b], 0, 2, links)
    # b's round-1 frame left before a's reached it; its round-2 frame acknowledges the epoch
    assert second[0].baseline_of.tolist() == [1]
    assert second[1].acks_to.tolist() == [0]
    third = exchange([a, b], 0, 3, links)
    assert third[0].baseline_of.tolist() == []


def test_a_dead_links_rest_goes_back_to_its_sender_once_and_a_reborn_one_starts_afresh() -> None:
    a, b = swarm(2)
    start = total([a, b])
    exchange([a, b], 0, 1, {0: [1], 1: [0]})
    exchange([a, b], 0, 2, {0: [1], 1: [0]}, lost={(0, 1)})
    stranded = a.sigma - b.into[0].rho
    assert stranded[0, 1] > 0
    exchange([a, b], 1, 1, {1: [0]})  # a no longer sends to b: its frame does not name b
    assert 0 not in b.into
    assert list(b.closed) == [(0, 1)]  # b reports the link's final rho ...
    assert np.allclose(total([a, b]) + stranded, start)
    exchange([a, b], 1, 2, {1: [0]})  # ... a hears the report and takes the rest back
    assert not a.closing
    assert np.allclose(a.reclaimed, stranded.sum(axis=0))
    assert np.allclose(total([a, b]), start, rtol=1e-12)
    exchange([a, b], 1, 3, {1: [0]})  # a's acknowledgement ends b's report
    assert not b.closed
    exchange([a, b], 1, 4, {1: [0]})
    assert np.allclose(a.reclaimed, stranded.sum(axis=0))  # taken back once, not twice
    exchange([a, b], 2, 1, {0: [1], 1: [0]})  # reborn: a fresh epoch and baseline
    assert b.into[0].epoch != 1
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
