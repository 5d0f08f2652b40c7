"""Whom a sensor sends its running sums to: the sensors it hears, and in real time the ones
whose beacons come late, but never one that left a clean link (its shares would be stranded)."""

import numpy as np

from coopsense.agents.link_memory import LinkMemory

R, DT, HOLD = 10.0, 0.1, 3
ME = np.array([0])
HERE = np.zeros((1, 2))


def memory_heard_at(tick: int) -> LinkMemory:
    """Sensor 0's memory: sensor 1 beaconed at tick `tick`, standing 1 away and still."""
    mem = LinkMemory(1, 2, 2)
    one = np.array([1])
    mem.note_beacons(tick, np.array([0]), one, np.array([[1.0, 0.0]]), np.zeros((1, 2)))
    return mem


def chosen(mem: LinkMemory, tick: int, *, realtime: bool, hold: int = HOLD) -> bool:
    return bool(mem.receivers(tick, HERE, ME, hold, R, DT, late_beacons=realtime)[0, 1])


def test_a_sensor_heard_this_tick_is_a_receiver() -> None:
    assert chosen(memory_heard_at(5), 5, realtime=False)
    assert chosen(memory_heard_at(5), 5, realtime=True)


def test_a_sensor_that_fell_silent_on_a_clean_link_is_dropped_even_in_real_time() -> None:
    mem = memory_heard_at(5)
    assert not chosen(mem, 6, realtime=False)
    assert not chosen(mem, 6, realtime=True)


def test_in_real_time_a_sensor_whose_beacon_came_late_stays_a_receiver_for_two_ticks() -> None:
    mem = memory_heard_at(5)
    mem.last_missed[0, 1] = 5  # its beacon of tick 5 came after the beacon phase
    # a hold of 1 tick holds nothing: what keeps it is the late beacon alone
    assert [chosen(mem, t, realtime=True, hold=1) for t in (6, 7, 8)] == [True, True, False]
    assert not chosen(mem, 6, realtime=False, hold=1)  # lockstep has no late beacons


def test_a_late_beacon_that_puts_its_sender_out_of_range_does_not_count() -> None:
    mem = memory_heard_at(5)
    mem.last_missed[0, 1] = 5
    mem.beacon_p[0, 1] = [100.0, 0.0]  # dead-reckoned 10 away a tick later: beyond 0.9 r
    assert not chosen(mem, 6, realtime=True)


def test_over_a_lossy_link_a_lost_beacon_is_held_for_the_hold_ticks() -> None:
    mem = memory_heard_at(5)
    mem.last_missed[0, 1] = 5  # a frame of its was lost at tick 5
    held = [chosen(mem, t, realtime=False) for t in range(6, 6 + HOLD)]
    assert held == [True, True, False]  # last heard at 5: kept while 5 >= t - HOLD + 1


def test_a_sensor_whose_token_went_is_not_held_until_its_beacon_comes_again() -> None:
    mem = memory_heard_at(5)
    mem.last_missed[0, 1] = 5  # lossy lately, as a crash looks from here: held...
    assert chosen(mem, 6, realtime=True)
    mem.gone(np.array([1]))  # ... but its token went: it is not
    assert not chosen(mem, 6, realtime=False)
    assert not chosen(mem, 6, realtime=True)
    mem.note_beacons(7, np.array([0]), np.array([1]), np.array([[1.0, 0.0]]), np.zeros((1, 2)))
    assert chosen(mem, 7, realtime=False)  # a new incarnation's beacon brings it back
