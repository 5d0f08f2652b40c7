"""The one rule for when a fault is due, as every part applies it: no transport, no clock."""

from __future__ import annotations

from coopsense.protocol.fault_schedule import FaultSchedule, due_at_sensors, is_due, when
from coopsense.protocol.messages import Fault


def kill(*sensors: int, at: int | None = None, note: str = "") -> Fault:
    return Fault(kind="kill", sensors=list(sensors), at_tick=at, note=note)


def test_a_fault_at_tick_5_is_not_due_at_4_is_due_at_5_and_is_returned_once() -> None:
    schedule = FaultSchedule()
    fault = kill(1, at=5)
    schedule.add(fault)
    assert schedule.due(4) == []
    assert schedule.pending == (fault,)
    assert schedule.due(5) == [fault]
    assert schedule.due(5) == []
    assert schedule.due(100) == []
    assert len(schedule) == 0


def test_a_fault_past_its_tick_when_looked_at_is_due_at_once() -> None:
    schedule = FaultSchedule([kill(1, at=3)])
    assert len(schedule.due(10)) == 1


def test_a_fault_with_no_tick_is_due_at_once_even_before_the_first_tick() -> None:
    for now in (-1, 0, 7):  # -1: the radio before any world state has come
        schedule = FaultSchedule([kill(2)])
        assert schedule.due(now) == [kill(2)]


def test_faults_come_out_in_the_order_heard_not_the_order_of_their_ticks() -> None:
    a, b, c, d = kill(1, at=7), kill(2), kill(3, at=2), kill(4, at=9)
    schedule = FaultSchedule()
    for fault in (a, b, c, d):
        schedule.add(fault)
    assert schedule.due(8) == [a, b, c]
    assert schedule.pending == (d,)


def test_the_same_fault_heard_twice_is_returned_twice() -> None:
    schedule = FaultSchedule([kill(1, at=2), kill(1, at=2)])
    assert schedule.due(1) == []
    assert schedule.due(2) == [kill(1, at=2), kill(1, at=2)]


def test_what_is_not_due_stays_in_order() -> None:
    early, late1, late2 = kill(1, at=1), kill(2, at=6, note="x"), kill(3, at=6, note="y")
    schedule = FaultSchedule([late1, early, late2])
    assert schedule.due(1) == [early]
    assert schedule.pending == (late1, late2)


def test_a_sender_sends_each_fault_two_ticks_before_it_is_due() -> None:
    schedule = FaultSchedule([kill(1, at=10), kill(2), kill(3, at=1)])
    # the world's state of tick 0 comes: the one with no tick and the one due at tick 1 go
    assert schedule.to_send(0) == [kill(2), kill(3, at=1)]
    assert schedule.to_send(7) == []
    assert schedule.to_send(8) == [kill(1, at=10)]
    assert len(schedule) == 0


def test_the_acknowledgement_says_from_when() -> None:
    assert when(kill(1), 4) == "from tick 4"
    assert when(kill(1, at=3), 4) == "from tick 4"
    assert when(kill(1, at=4), 4) == "from tick 4"
    assert when(kill(1, at=9), 4) == "scheduled for tick 9"
    assert is_due(kill(1, at=9), 9)
    assert not is_due(kill(1, at=9), 8)


# -- a sensor batch: a kill or pause at T waits for each of its sensors to have done T - 1 -----


def test_a_kill_at_tick_5_waits_until_the_sensor_has_done_tick_4() -> None:
    fault = kill(3, at=5)
    assert not due_at_sensors(fault, {3: 4})  # completed tick 3: it still has tick 4 to do
    assert due_at_sensors(fault, {3: 5})  # completed tick 4
    assert due_at_sensors(fault, {3: 8})  # already further on


def test_a_kill_waits_for_the_slowest_sensor_it_names_and_only_for_those() -> None:
    fault = kill(1, 2, at=5)
    assert not due_at_sensors(fault, {1: 5, 2: 4})
    assert not due_at_sensors(fault, {1: 4, 2: 5})
    assert due_at_sensors(fault, {1: 5, 2: 5, 7: 0})  # sensor 7, far behind, is not named


def test_a_sensor_that_does_not_run_is_waited_for_by_no_one() -> None:
    assert due_at_sensors(kill(3, at=5), {})
    assert due_at_sensors(kill(2, 3, at=5), {2: 5})


def test_a_pause_waits_as_a_kill_does() -> None:
    pause = Fault(kind="pause", sensors=[3], seconds=1.0, at_tick=5)
    assert not due_at_sensors(pause, {3: 4})
    assert due_at_sensors(pause, {3: 5})


def test_at_a_batch_a_restart_and_a_fault_with_no_tick_apply_at_once() -> None:
    restart = Fault(kind="restart", sensors=[3, 4], at_tick=9)
    assert due_at_sensors(restart, {3: 0})  # 3 runs and is far behind; 4 comes back now
    assert due_at_sensors(kill(3), {3: 0})


def test_the_batch_sweep_takes_what_is_due_and_keeps_the_rest_in_order() -> None:
    waits1, now, waits2 = kill(1, at=5), kill(2, at=3), kill(3, at=6)
    schedule = FaultSchedule([waits1, now, waits2])
    ticks = {1: 2, 2: 3, 3: 2}
    assert list(schedule.due_at_sensors(lambda: ticks)) == [now]
    assert schedule.pending == (waits1, waits2)
    ticks = {1: 5, 3: 6}
    assert list(schedule.due_at_sensors(lambda: ticks)) == [waits1, waits2]
    assert len(schedule) == 0


def test_the_batch_sweep_sees_what_the_fault_before_did() -> None:
    # sensor 3 is not running: the restart is due; once applied, 3 runs again from its
    # checkpoint of tick 1 (at tick 2), and the kill at tick 5 must wait for it
    restart, later_kill = Fault(kind="restart", sensors=[3]), kill(3, at=5)
    schedule = FaultSchedule([restart, later_kill])
    running: dict[int, int] = {}
    taken = []
    for fault in schedule.due_at_sensors(lambda: dict(running)):  # a fresh look each time
        taken.append(fault)
        if fault.kind == "restart":
            running[3] = 2
    assert taken == [restart]
    assert schedule.pending == (later_kill,)


def test_a_batch_sweep_stopped_early_loses_nothing() -> None:
    a, b, c, d = kill(1), kill(2, at=9), kill(3), kill(4)
    schedule = FaultSchedule([a, b, c, d])
    sweep = schedule.due_at_sensors(lambda: {2: 0})
    assert next(sweep) == a
    assert next(sweep) == c  # b waits for sensor 2
    sweep.close()
    added = kill(5)
    schedule.add(added)
    assert schedule.pending == (b, d, added)


def test_a_fault_heard_during_a_sweep_waits_for_the_next_one_behind_those_kept() -> None:
    waits = kill(3, at=9)
    schedule = FaultSchedule([kill(1), waits])
    taken = []
    for fault in schedule.due_at_sensors(lambda: {3: 0}):
        taken.append(fault)
        schedule.add(kill(2))
    assert taken == [kill(1)]
    assert schedule.pending == (waits, kill(2))
