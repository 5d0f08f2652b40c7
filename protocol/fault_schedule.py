"""When a fault is due: the one rule every part of the swarm applies, sans-IO.

A `Fault` (`protocol.messages`) with `at_tick` T applies from tick T on; one with no
`at_tick` (None), or with a T already past, applies at once. Every part keeps the faults it
heard in a `FaultSchedule` and asks it, at each tick it reaches, which are due:

- the world, as it opens tick T: `due(T)` (a sensor killed at T does not get tick T);
- the radio, when the world's state of tick T comes: `due(T)`;
- a sensor batch, per sensor: `due_at_sensors(at)`. A kill or a pause at T applies once each
  of its sensors that runs has completed tick T - 1, i.e. is at tick T itself: in lockstep
  (where the world sends a killed sensor no tick T) the sensor then does exactly the ticks
  0 .. T - 1, so a run with a kill is reproducible. Any other fault is due at once there (a
  restart names sensors that are not running: they are at no tick);
- whoever sends faults, following the world's states: `to_send(T)` when the state of tick T
  comes sends each fault `SEND_LEAD` ticks before it is due, so every part has it in time.

Nothing here reads a clock, sleeps or does I/O: the caller says which tick it is at.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterable, Mapping

from coopsense.protocol.messages import Fault

SEND_LEAD = 2  # ticks before its `at_tick` a sender sends a fault (`FaultSchedule.to_send`)
WAITS_FOR_SENSORS = frozenset({"kill", "pause"})  # kinds a batch applies at its sensors' ticks


def is_due(fault: Fault, tick: int) -> bool:
    """Whether `fault` applies at `tick`: it has no `at_tick`, or `at_tick <= tick`."""
    return fault.at_tick is None or fault.at_tick <= tick


def when(fault: Fault, now: int) -> str:
    """From which tick a fault heard at tick `now` applies, for an acknowledgement."""
    if is_due(fault, now):
        return f"from tick {now}"
    return f"scheduled for tick {fault.at_tick}"


def due_at_sensors(fault: Fault, at: Mapping[int, int]) -> bool:
    """Whether a sensor batch applies `fault` now, its running sensors being at the ticks `at`
    (sensor -> the tick it does next, i.e. its completed tick + 1; a sensor that does not run
    is not in `at`). A kill or pause with an `at_tick` is due once it is due (`is_due`) at the
    tick of every sensor it names that runs (one that does not run is waited for by no one);
    every other fault is due at once."""
    if fault.kind not in WAITS_FOR_SENSORS or fault.at_tick is None:
        return True
    return all(is_due(fault, at[i]) for i in fault.sensors if i in at)


class FaultSchedule:
    """The faults a part heard and has not applied yet, in the order it heard them.

    Guarantees: a fault added is returned by exactly one of `due`, `to_send` or
    `due_at_sensors`, once (a fault added twice is returned twice); faults are returned in the
    order they were added, whatever their ticks; the faults not returned stay pending, in
    that order.
    """

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self._pending: list[Fault] = list(faults)

    def add(self, fault: Fault) -> None:
        """Keep `fault` until it is due."""
        self._pending.append(fault)

    @property
    def pending(self) -> tuple[Fault, ...]:
        """The faults not returned yet, in the order they were added."""
        return tuple(self._pending)

    def __len__(self) -> int:
        return len(self._pending)

    def due(self, tick: int) -> list[Fault]:
        """Remove and return the faults due at `tick` (`is_due`), in the order added."""
        due = [f for f in self._pending if is_due(f, tick)]
        self._pending = [f for f in self._pending if not is_due(f, tick)]
        return due

    def to_send(self, tick: int) -> list[Fault]:
        """For a sender following the world's states: remove and return the faults to send
        when the state of `tick` comes, i.e. those due within `SEND_LEAD` ticks (at once for
        one with no `at_tick`), in the order added."""
        return self.due(tick + SEND_LEAD)

    def due_at_sensors(self, at: Callable[[], Mapping[int, int]]) -> Generator[Fault, None, None]:
        """For a sensor batch: remove and yield, in the order added, each pending fault that
        `due_at_sensors` says is due, `at()` giving the running sensors' ticks. `at()` is asked
        again for each fault, so applying one fault before taking the next (a restart, then a
        kill of the sensor it brought back) is seen by the next. A fault yielded is taken even
        if the caller stops there; the faults not looked at yet, and those added meanwhile,
        stay pending after the ones that were not due."""
        looked, self._pending = self._pending, []
        kept: list[Fault] = []
        try:
            while looked:
                fault = looked.pop(0)
                if due_at_sensors(fault, at()):
                    yield fault
                else:
                    kept.append(fault)
        finally:
            self._pending[:0] = [*kept, *looked]
