"""The nemesis's schedule (cli/reliability/nemesis.py), without transport: seeded, bounded,
and ending in a final heal."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.cli.reliability.nemesis import Nemesis, plan
from coopsense.protocol.messages import Fault

GROUPS = [list(range(5)), list(range(5, 10))]


def a_plan(seed: int, *, signals: bool = True, seconds: float = 120.0) -> Nemesis:
    return plan(seed, 10, 4.0, int(seconds * 4), 40, signals=signals, groups=GROUPS)


def test_the_same_seed_gives_the_same_schedule_and_another_seed_another() -> None:
    a, b, c = a_plan(7), a_plan(7), a_plan(8)
    assert a.faults == b.faults
    assert a.signals == b.signals
    assert a.describe() == b.describe()
    assert a.faults != c.faults


def test_a_long_nemesis_draws_every_kind_of_fault() -> None:
    nem = a_plan(3, seconds=600.0)
    kinds = {f.kind for f in nem.faults}
    assert kinds == {"kill", "restart", "pause", "loss", "latency", "partition", "heal"}
    assert {s.kind for s in nem.signals} == {"sigstop", "sigkill"}
    models = {f.loss["model"] for f in nem.faults if f.kind == "loss" and f.loss}
    assert models == {"bernoulli", "gilbert_elliott", "none"}
    stops = [s for s in nem.signals if s.kind == "sigstop"]
    assert all(s.seconds == 6.0 for s in stops)  # three leases of 2 s


def test_without_signals_none_are_drawn() -> None:
    assert not a_plan(3, signals=False, seconds=600.0).signals


def final_heal(nem: Nemesis) -> list[Fault]:
    return [f for f in nem.faults if f.at_tick == nem.heal_tick]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_every_plan_keeps_its_invariants_and_ends_with_a_final_heal(
    seed: int, signals: bool
) -> None:
    nem = a_plan(seed, signals=signals)
    assert nem.ticks == nem.heal_tick + 8 + 40  # 2 s to rejoin, then the quiet ticks
    ticks = [f.at_tick for f in nem.faults]
    assert all(t is not None and 0 < t <= nem.heal_tick for t in ticks)
    assert ticks == sorted(ticks)  # type: ignore[type-var]
    # never more than half of the sensors down at once, and all up after the heal
    assert all(len(nem.down_at(t)) <= 5 for t in range(nem.ticks))
    assert not any(nem.down_at(t) for t in range(nem.heal_tick + 8, nem.ticks))
    # the final heal: the network whole, nothing left killed
    last = final_heal(nem)
    kinds = [f.kind for f in last]
    assert {"heal", "loss", "latency"} <= set(kinds)
    assert any(f.kind == "loss" and f.loss == {"model": "none"} for f in last)
    assert any(f.kind == "latency" and f.latency_ms == f.jitter_ms == 0 for f in last)
    killed: set[int] = set()
    for f in nem.faults:
        if f.kind in ("kill", "pause"):
            assert not killed & set(f.sensors), "a sensor down is never taken again"
        if f.kind == "kill":
            killed |= set(f.sensors)
        elif f.kind == "restart":
            assert set(f.sensors) <= killed
            killed -= set(f.sensors)
    assert not killed
    # one window of a kind at a time: each opened is closed before the next
    for kind, closes in (("partition", "heal"), ("latency", "latency"), ("loss", "loss")):
        opened = False
        for f in nem.faults:
            ends = f.kind == closes and (
                kind == "partition"
                or (kind == "loss" and f.loss == {"model": "none"})
                or (kind == "latency" and f.latency_ms == 0)
            )
            if ends:
                opened = False
            elif f.kind == kind:
                assert not opened
                opened = True
        assert not opened
    kills = [s.at_tick for s in nem.signals if s.kind == "sigkill"]
    assert all(b - a >= 100 for a, b in itertools.pairwise(kills))  # 25 s
    # signals, with nothing else down meanwhile, end before the heal
    for s in nem.signals:
        assert s.at_tick < nem.heal_tick
        assert nem.down_at(s.at_tick) == frozenset(GROUPS[s.batch])


def test_partitions_cut_the_whole_swarm_in_two() -> None:
    nem = a_plan(11, seconds=600.0)
    cuts = [f.groups for f in nem.faults if f.kind == "partition"]
    assert cuts
    for groups in cuts:
        assert len(groups) == 2
        assert sorted(groups[0] + groups[1]) == list(range(10))
        assert all(len(g) >= 2 for g in groups)


@pytest.mark.parametrize(
    ("args", "said"),
    [
        ((1, 10, 4.0, 0, 40), "some ticks"),
        ((1, 1, 4.0, 100, 40), "2 sensors"),
        ((1, 10, 0.0, 100, 40), "tick rate"),
    ],
)
def test_a_plan_with_no_room_is_refused(args: tuple[int, int, float, int, int], said: str) -> None:
    with pytest.raises(ValueError, match=said):
        plan(*args)
