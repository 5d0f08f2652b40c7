"""The real-time phase schedule on a simulated clock: deadlines, early ends, late frames."""

from dataclasses import dataclass, field

from coopsense.agents.phase_clock import PhaseClock

PHASE = 0.015


@dataclass
class Bundle:
    tick: int
    round: int
    heard: list[int] = field(default_factory=list)


def test_phases_end_at_their_deadlines_counted_from_the_ticks_start() -> None:
    clock: PhaseClock[Bundle] = PhaseClock(PHASE)
    assert clock.wait_for(100.0, idle_poll=1.0) == 1.0  # no tick: the idle poll
    clock.start(10.0)
    assert abs(clock.wait_for(10.004, 1.0) - 0.011) < 1e-12
    assert not clock.phase_over(10.0149)
    assert clock.phase_over(10.015)
    clock.end_phase(10.015, (0, 0))
    assert abs(clock.deadline - 10.030) < 1e-12  # type: ignore[operator]


def test_only_the_deadline_ends_a_phase_however_much_came_and_it_gets_all_of_it() -> None:
    clock: PhaseClock[Bundle] = PhaseClock(PHASE)
    clock.start(0.0)
    clock.end_phase(0.015, (5, 0))
    clock.hold(Bundle(5, 1, [2]))
    clock.hold(Bundle(5, 1, [3]))
    assert not clock.phase_over(0.029)
    assert clock.phase_over(0.030)
    got = clock.end_phase(0.030, (5, 1))
    assert [b.heard for b in got] == [[2], [3]]
    assert abs(clock.deadline - 0.045) < 1e-12  # type: ignore[operator]


def test_a_phase_that_ends_over_half_a_phase_late_is_an_overrun() -> None:
    clock: PhaseClock[Bundle] = PhaseClock(PHASE)
    clock.start(0.0)
    clock.end_phase(0.020, (0, 0))  # 5 ms late: within half a phase
    assert clock.counts["phase-overrun"] == 0
    clock.end_phase(0.040, (0, 1))  # deadline 0.030, 10 ms late
    assert clock.counts["phase-overrun"] == 1


def test_late_frames_go_with_the_next_phase_and_old_ticks_are_shed() -> None:
    clock: PhaseClock[Bundle] = PhaseClock(PHASE)
    clock.start(0.0)
    for slot in [(7, 2), (8, 5), (9, 0), (9, 1)]:
        clock.hold(Bundle(*slot))
    got = clock.end_phase(0.015, (9, 0))
    # tick 7 is more than one behind: shed unread; tick 8's and this phase's go to the node
    assert [(b.tick, b.round) for b in got] == [(8, 5), (9, 0)]
    assert clock.counts["shed-bundles"] == 1
    assert list(clock.waiting) == [(9, 1)]


def test_between_ticks_the_slots_of_ticks_done_are_handed_over() -> None:
    clock: PhaseClock[Bundle] = PhaseClock(PHASE)
    for slot in [(3, 4), (3, 5), (4, 0)]:
        clock.hold(Bundle(*slot))
    assert [slot for slot, _ in clock.late(completed_tick=3)] == [(3, 4), (3, 5)]
    assert list(clock.waiting) == [(4, 0)]
    assert clock.clear() == 1
    assert clock.deadline is None
