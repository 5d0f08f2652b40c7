"""A nemesis: a seeded, random schedule of faults over a real-time mission, sans-IO.

`plan(...)` draws, from a seed alone, the faults a mission suffers during its first
`nemesis_ticks` ticks, Jepsen-style: kills of a few sensors (each restarted later), pauses,
loss (Bernoulli or Gilbert-Elliott), latency with jitter, partitions into two groups (each
healed later) and, if asked, real signals to a sensor worker process (SIGSTOP for three leases
then SIGCONT, or SIGKILL, after which `coopsense run`'s supervisor starts it again). Then comes
a final heal (heal, loss none, latency 0, every sensor still killed restarted) and, after a
few ticks for the restarted to rejoin, the scenario's `consensus.quiet_ticks` quiet ticks.

Invariants of every plan (tests/cli/reliability/test_nemesis.py):

- the same arguments give the same plan;
- at no tick are more than `max_down` of the sensors down (killed and not yet back, paused,
  or run by a signalled worker), each counted from its fault's tick until a margin after it
  is due back; a sensor is never killed or paused while it is down; two SIGKILLs are 25 s
  apart or more (the supervisor starts a worker again at most 3 times in any 60 s);
- one loss window, one latency window and one partition at a time, each closed (loss none,
  latency 0, heal) before the next of its kind opens, or by the final heal;
- every fault's tick is before the final heal's, and everything ends there: after it no
  sensor is down and the network is whole.

Nothing here reads a clock or does I/O; the caller runs the plan (cli/reliability/run_nemesis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from coopsense.protocol.messages import Fault

SignalKind = Literal["sigstop", "sigkill"]
KINDS = ("kill", "pause", "loss", "latency", "partition")
SIGNALS: tuple[SignalKind, ...] = ("sigstop", "sigkill")
_GAP_SECONDS = (2.0, 6.0)  # between two faults' starts
_WINDOW_SECONDS = (4.0, 15.0)  # how long a kill, loss, latency or partition lasts
_PAUSE_SECONDS = (1.0, 4.0)
_BACK_SECONDS = 2.0  # a sensor due back is counted down this much longer (it rejoins)
_WORKER_BACK_SECONDS = 10.0  # a signalled worker's: a process starting again takes seconds
_FREEZE_LEASES = 3  # a SIGSTOP lasts this many leases
# between two SIGKILLs: the supervisor starts a worker again at most 3 times in any 60 s
_SIGKILL_EVERY_SECONDS = 25.0


@dataclass(frozen=True)
class Signal:
    """A real signal to sensor worker `batch` (its place in `split_ids`) at `at_tick`: SIGKILL,
    or SIGSTOP and, `seconds` later, SIGCONT."""

    kind: SignalKind
    batch: int
    at_tick: int
    seconds: float = 0.0


@dataclass
class Nemesis:
    """A plan: the faults and signals, by tick, and the mission they fit."""

    seed: int
    sensors: int
    tick_rate: float
    nemesis_ticks: int  # faults start before this tick
    heal_tick: int  # the final heal
    ticks: int  # the mission's, quiet ticks included
    quiet_ticks: int
    faults: list[Fault] = field(default_factory=list)  # in tick order, the final heal last
    signals: list[Signal] = field(default_factory=list)
    down: list[tuple[int, int, frozenset[int]]] = field(default_factory=list)  # [from, to)

    def down_at(self, tick: int) -> frozenset[int]:
        """The sensors the plan has down at `tick`."""
        return frozenset(i for lo, hi, ids in self.down if lo <= tick < hi for i in ids)

    def describe(self) -> list[str]:
        """One line per fault or signal, in tick order."""
        rows: list[tuple[int, str]] = [(f.at_tick or 0, describe(f)) for f in self.faults]
        for s in self.signals:
            how = f" for {s.seconds:g} s, then SIGCONT" if s.kind == "sigstop" else ""
            rows.append((s.at_tick, f"{s.kind.upper()} sensor worker {s.batch}{how}"))
        return [f"tick {t:5d}: {what}" for t, what in sorted(rows, key=lambda r: r[0])]


def describe(f: Fault) -> str:
    """A fault in a few words."""
    if f.kind == "loss":
        return _describe_loss(f.loss or {})
    said = {
        "pause": f"pause sensor {f.sensors} for {f.seconds:g} s",
        "latency": f"latency {f.latency_ms:g} +- {f.jitter_ms:g} ms",
        "partition": "partition " + " | ".join(str(g) for g in f.groups),
    }
    return said.get(f.kind, f"{f.kind} sensors {f.sensors}" if f.sensors else f.kind)


def _describe_loss(spec: dict[str, Any]) -> str:
    if spec.get("model") == "bernoulli":
        return f"loss bernoulli p={spec['p']:.2f}"
    if spec.get("model") == "gilbert_elliott":
        return (
            f"loss gilbert_elliott good->bad {spec['p_good_to_bad']:.2f}, "
            f"bad->good {spec['p_bad_to_good']:.2f}"
        )
    return "loss none"


@dataclass
class _Drawing:
    """The plan as it is drawn."""

    rng: np.random.Generator
    nem: Nemesis
    max_down: int
    lease: float
    groups: list[list[int]]
    lanes: dict[str, int] = field(default_factory=dict)  # kind -> tick its window closes
    killed: dict[int, int] = field(default_factory=dict)  # sensor -> tick it is back, if not
    # restarted before the final heal (then it is restarted there)

    def ticks(self, lo: float, hi: float) -> int:
        return max(1, round(float(self.rng.uniform(lo, hi)) * self.nem.tick_rate))

    def up_over(self, lo: int, hi: int) -> list[int]:
        """The sensors the plan has up at every tick of [lo, hi)."""
        down = {i for a, b, ids in self.nem.down if a < hi and lo < b for i in ids}
        return [i for i in range(self.nem.sensors) if i not in down]

    def room(self, lo: int, hi: int) -> int:
        """How many more sensors may go down over [lo, hi)."""
        worst = max((len(self.nem.down_at(t)) for t in range(lo, hi)), default=0)
        return self.max_down - worst

    def add(self, fault: Fault) -> None:
        self.nem.faults.append(fault)


def plan(
    seed: int,
    sensors: int,
    tick_rate: float,
    nemesis_ticks: int,
    quiet_ticks: int,
    *,
    max_down: float = 0.5,
    signals: bool = False,
    lease: float = 2.0,
    groups: list[list[int]] | None = None,
) -> Nemesis:
    """Draw a plan from `seed` for `sensors` sensors at `tick_rate` ticks/s: faults start in
    ticks [1, nemesis_ticks), at most a fraction `max_down` of the sensors down at once;
    with `signals`, real signals too, to the sensor workers running `groups` (SIGSTOP for
    three leases of `lease` s). Raises ValueError on arguments that leave no room."""
    if sensors < 2 or tick_rate <= 0 or nemesis_ticks < 1 or quiet_ticks < 0:
        raise ValueError("a nemesis needs 2 sensors or more, a tick rate and some ticks")
    if not 0 < max_down < 1:
        raise ValueError("max_down is a fraction of the sensors, above 0 and below 1")
    back = math.ceil(_BACK_SECONDS * tick_rate)
    heal = nemesis_ticks
    nem = Nemesis(
        seed, sensors, tick_rate, nemesis_ticks, heal, heal + back + quiet_ticks, quiet_ticks
    )
    d = _Drawing(
        np.random.default_rng([seed, 0x4E454D]),
        nem,
        max(1, math.floor(max_down * sensors)),
        lease,
        groups or [list(range(sensors))],
    )
    kinds = [*KINDS, *(SIGNALS if signals else ())]
    t = d.ticks(*_GAP_SECONDS)
    while t < heal:
        kind = kinds[int(d.rng.integers(len(kinds)))]
        _DRAW[kind](d, t, kind)
        t += d.ticks(*_GAP_SECONDS)
    _final_heal(d)
    nem.faults.sort(key=lambda f: f.at_tick or 0)  # stable: the final heal stays last
    return nem


def _kill(d: _Drawing, t: int, _: str) -> None:
    heal, back = d.nem.heal_tick, math.ceil(_BACK_SECONDS * d.nem.tick_rate)
    end = min(t + d.ticks(*_WINDOW_SECONDS), heal)
    up = d.up_over(t, end + back)
    k = min(int(d.rng.integers(1, 3)), d.room(t, end + back), len(up))
    if k < 1:
        return
    ids = sorted(int(i) for i in d.rng.choice(up, size=k, replace=False))
    d.add(Fault(kind="kill", sensors=ids, at_tick=t, ident=f"nemesis-{t}-kill"))
    d.nem.down.append((t, end + back, frozenset(ids)))
    if end < heal:
        d.add(Fault(kind="restart", sensors=ids, at_tick=end, ident=f"nemesis-{end}-restart"))
    else:
        d.killed |= dict.fromkeys(ids, end)


def _pause(d: _Drawing, t: int, _: str) -> None:
    seconds = round(float(d.rng.uniform(*_PAUSE_SECONDS)), 1)
    end = t + math.ceil((seconds + _BACK_SECONDS) * d.nem.tick_rate)
    up = d.up_over(t, end)
    if end >= d.nem.heal_tick or not up or d.room(t, end) < 1:
        return
    i = int(d.rng.choice(up))
    d.add(Fault(kind="pause", sensors=[i], seconds=seconds, at_tick=t, ident=f"nemesis-{t}-pause"))
    d.nem.down.append((t, end, frozenset([i])))


def _network(d: _Drawing, t: int, kind: str) -> None:
    """A loss, latency or partition window, closed at its end or by the final heal."""
    if d.lanes.get(kind, 0) > t:
        return
    end = min(t + d.ticks(*_WINDOW_SECONDS), d.nem.heal_tick)
    d.lanes[kind] = end
    d.add(_network_fault(d, kind, t))
    if end < d.nem.heal_tick:
        d.add(_closing(kind, end))


def _network_fault(d: _Drawing, kind: str, t: int) -> Fault:
    ident = f"nemesis-{t}-{kind}"
    rng = d.rng
    if kind == "loss":
        spec: dict[str, Any] = (
            {"model": "bernoulli", "p": round(float(rng.uniform(0.1, 0.5)), 2)}
            if rng.random() < 0.5
            else {
                "model": "gilbert_elliott",
                "p_good_to_bad": round(float(rng.uniform(0.05, 0.2)), 2),
                "p_bad_to_good": round(float(rng.uniform(0.2, 0.5)), 2),
            }
        )
        return Fault(kind="loss", loss=spec, at_tick=t, ident=ident)
    if kind == "latency":
        ms = round(float(rng.uniform(10, 80)))
        jitter = round(float(rng.uniform(0, ms)))
        return Fault(kind="latency", latency_ms=ms, jitter_ms=jitter, at_tick=t, ident=ident)
    order = [int(i) for i in rng.permutation(d.nem.sensors)]
    cut = int(rng.integers(max(1, d.nem.sensors // 4), d.nem.sensors - d.nem.sensors // 4))
    groups = [sorted(order[:cut]), sorted(order[cut:])]
    return Fault(kind="partition", groups=groups, at_tick=t, ident=ident)


def _closing(kind: str, t: int) -> Fault:
    """What ends a network window: loss none, latency 0, heal."""
    ident = f"nemesis-{t}-end-{kind}"
    if kind == "loss":
        return Fault(kind="loss", loss={"model": "none"}, at_tick=t, ident=ident)
    if kind == "latency":
        return Fault(kind="latency", latency_ms=0, jitter_ms=0, at_tick=t, ident=ident)
    return Fault(kind="heal", at_tick=t, ident=ident)


def _signal(d: _Drawing, t: int, kind: str) -> None:
    """A real signal to one sensor worker, while none of the sensors is down otherwise: the
    worker takes all of its sensors down until a while after it runs again."""
    batch = int(d.rng.integers(len(d.groups)))
    ids = frozenset(d.groups[batch])
    seconds = _FREEZE_LEASES * d.lease if kind == "sigstop" else 0.0
    end = t + math.ceil((seconds + _WORKER_BACK_SECONDS) * d.nem.tick_rate)
    if (
        end >= d.nem.heal_tick
        or d.room(t, end) < len(ids)
        or len(d.up_over(t, end)) < d.nem.sensors
    ):
        return
    sig: SignalKind = "sigstop" if kind == "sigstop" else "sigkill"
    spacing = _SIGKILL_EVERY_SECONDS * d.nem.tick_rate
    if sig == "sigkill" and any(
        s.kind == "sigkill" and t - s.at_tick < spacing for s in d.nem.signals
    ):
        return
    d.nem.signals.append(Signal(sig, batch, t, seconds))
    d.nem.down.append((t, end, ids))


def _final_heal(d: _Drawing) -> None:
    """Everything back at the final heal: the network whole, every sensor still killed
    restarted."""
    h = d.nem.heal_tick
    for kind in ("partition", "loss", "latency"):
        d.add(_closing(kind, h))
    if d.killed:
        ids = sorted(d.killed)
        d.add(Fault(kind="restart", sensors=ids, at_tick=h, ident=f"nemesis-{h}-restart"))


_DRAW = {
    "kill": _kill,
    "pause": _pause,
    "loss": _network,
    "latency": _network,
    "partition": _network,
    "sigstop": _signal,
    "sigkill": _signal,
}
