"""The nemesis run: a real-time mission under a seeded random schedule of faults
(`cli.reliability.nemesis`), then four verdicts.

After the final heal and the quiet ticks the run checks, from the mission's own record:

1. no NaN: no surviving map is NaN where the swarm observed, and the books are finite;
2. no part died that was not killed: every sensor the world saw go was down by the plan then
   (a kill, a pause, a signalled worker), every one is back at the end, and the supervisor
   started a worker again only after a SIGKILL the nemesis sent;
3. the books balance to 1e-9 (`EmulatorResult.mass_error`), each killed sensor's own readings at
   its crash counted as lost (every survivor undid it: nothing else of it is left anywhere),
   and say, over all crashes, what they took (their own readings since their last checkpoint)
   against what they held (what a crash took before undos). A signalled worker (SIGKILL, or
   SIGSTOP past its lease, after which it starts itself again) takes its sensors' books with
   it; the survivors undid them all the same, so the running sensors' books balance without
   theirs, which the verdict then says;
4. every surviving map's RMSE at most 1.25x the fusion centre's (the kill row's bound).

`coopsense reliability --nemesis SECONDS --seed S` runs it; tests/cli/reliability runs a short
one.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from collections import Counter
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import truth
from coopsense.cli.mission.orchestrate import EmulatorResult, split_ids
from coopsense.cli.reliability.check import RMSE_BOUND, Check
from coopsense.cli.reliability.checks import SENSORS, emulate, pids_of, scenario
from coopsense.cli.reliability.nemesis import Nemesis, Signal, describe, plan
from coopsense.protocol.access import AccessPlan
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Fault, WorldState

TICK_RATE = 4.0  # ticks/s: phases of 38 ms, as the latency check's (10/s is load-sensitive)
QUIET_TICKS = 40  # 10 s at 4 ticks/s: sensing off, the consensus settles
SIGNAL_LEASE = 2.0  # seconds: the swarm's lease when signals are sent (a SIGSTOP: 3 of them)
BOOKS_BOUND = 1e-9
_SLACK_SECONDS = 2.0  # a sensor seen gone this long around its planned down time is explained


@dataclass
class Verdict:
    name: str
    measured: str
    passed: bool | None  # None: not given (see measured)


@dataclass
class NemesisRun:
    """A nemesis run: its plan, what happened (the history) and the verdicts."""

    nemesis: Nemesis
    seconds: float
    history: list[dict[str, Any]] = field(default_factory=list)  # tick, wall, kind, what
    verdicts: list[Verdict] = field(default_factory=list)
    crashes: list[dict[str, Any]] = field(default_factory=list)  # `EmulatorResult.crashes`
    happened: bool = False  # every planned fault logged, every signal sent
    error: str = ""

    @property
    def passed(self) -> bool:
        return (
            self.happened and not self.error and all(v.passed is not False for v in self.verdicts)
        )

    def check(self) -> Check:
        """The run as a row of the reliability report."""
        nem = self.nemesis
        kinds: Counter[str] = Counter(
            f.kind for f in nem.faults if (f.at_tick or 0) < nem.heal_tick
        )
        kinds.update(s.kind.upper() for s in nem.signals)
        drawn = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
        row = Check(
            f"nemesis, {self.seconds:g} s, seed {nem.seed}",
            f"random faults for {self.seconds:g} s of real time ({nem.tick_rate:g} ticks/s, "
            f"{nem.sensors} sensors, at most half down at once): {drawn}; final heal at tick "
            f"{nem.heal_tick}, then {nem.quiet_ticks} quiet ticks of {nem.ticks}",
            "no NaN; no part died that was not killed; the books balance to 1e-9 with the "
            "killed sensors' own readings at their crash counted as lost (after a signal, "
            "without the books the process took with it); every surviving map RMSE at most "
            "1.25x the "
            "fusion centre's",
        )
        row.measured = {v.name: v.measured for v in self.verdicts}
        if self.error:
            row.measured["error"] = self.error
        row.happened = self.happened
        row.held = self.passed
        return row


def nemesis_plan(seconds: float, seed: int, *, signals: bool = False) -> Nemesis:
    """The plan of a nemesis of `seconds` of real time at TICK_RATE, 10 sensors in two workers."""
    return plan(
        seed,
        SENSORS,
        TICK_RATE,
        max(1, round(seconds * TICK_RATE)),
        QUIET_TICKS,
        signals=signals,
        lease=SIGNAL_LEASE,
        groups=split_ids(SENSORS, 2),
    )


def run_nemesis(seconds: float, seed: int, *, signals: bool = False) -> NemesisRun:
    """Run the mission under the nemesis, and judge it."""
    nem = nemesis_plan(seconds, seed, signals=signals)
    emulator: dict[str, Any] = {"timing": "realtime", "tick_rate": TICK_RATE}
    if signals:
        emulator["lease"] = SIGNAL_LEASE
    sc = scenario(
        nem.ticks, seed=seed, consensus={"quiet_ticks": nem.quiet_ticks}, emulator=emulator
    )
    swarm = f"nemesis-{seed}"
    sent: list[dict[str, Any]] = []
    run = NemesisRun(nem, seconds)
    try:
        # the mission's own length, and as long again for its start and end under load
        timeout = 2 * nem.ticks / nem.tick_rate + 120
        result = emulate(
            sc, swarm, nem.faults, during=_signaller(swarm, nem, sent), timeout=timeout
        )
    except Exception as err:  # noqa: BLE001 - a mission that fails outright is a failed run
        run.error = repr(err)[:300]
        run.history = sent
        return run
    run.history = history(result, sent)
    logged = {f.get("ident") for f in result.faults}
    signalled = [s for s in sent if s.get("pid")]
    run.happened = all(f.ident in logged for f in nem.faults) and len(signalled) == len(nem.signals)
    run.verdicts = judge(result, nem, sent)
    run.crashes = result.crashes()
    return run


def history(result: EmulatorResult, sent: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every fault the world applied and every sensor it saw go and come back, with the
    signals sent, by wall time (seconds from the first tick)."""
    rows = [
        {"tick": f["tick"], "wall": f["wall"], "kind": f["kind"], "what": _said(f)}
        for f in result.faults
    ]
    return sorted([*rows, *sent], key=lambda r: (r["wall"], r["tick"]))


def _said(logged: dict[str, Any]) -> str:
    if logged["kind"] in ("gone", "back"):
        return f"sensor {logged['sensors'][0]} {logged['kind']}"
    fields = {k: v for k, v in logged.items() if k in Fault.model_fields}
    return describe(Fault.model_validate(fields))


def judge(result: EmulatorResult, nem: Nemesis, sent: list[dict[str, Any]]) -> list[Verdict]:
    """The four verdicts on a finished nemesis mission."""
    return [_no_nan(result), _no_death(result, nem, sent), _books(result, sent), _rmse(result)]


def _no_nan(result: EmulatorResult) -> Verdict:
    seen = result.centralized_confidence > 0
    alive = result.alive_at_end
    nan = int(np.isnan(result.maps[STREAM][alive][:, seen]).sum())
    books = [v for b in result.sensor_books for v in b.values()]
    bad_books = sum(1 for v in books if not math.isfinite(v))
    return Verdict(
        "NaN where observed / in the books",
        f"{nan} / {bad_books}",
        nan == 0 and bad_books == 0 and bool(alive),
    )


def _no_death(result: EmulatorResult, nem: Nemesis, sent: list[dict[str, Any]]) -> Verdict:
    slack = math.ceil(_SLACK_SECONDS * nem.tick_rate)
    unexplained = sorted(
        {
            i
            for f in result.faults
            if f["kind"] == "gone"
            for i in f["sensors"]
            if not any(i in nem.down_at(t) for t in range(f["tick"] - slack, f["tick"] + slack))
        }
    )
    missing = sorted(set(range(nem.sensors)) - set(result.alive_at_end))
    kills = sum(1 for s in sent if s["kind"] == "SIGKILL")
    restarts = sum(result.restarts.values())
    gone = sum(1 for f in result.faults if f["kind"] == "gone")
    return Verdict(
        "sensors gone / gone unexplained / not back at the end; workers restarted / SIGKILLs",
        f"{gone} / {unexplained or 0} / {missing or 0}; {restarts} / {kills}",
        not unexplained and not missing and restarts == kills,
    )


def _books(result: EmulatorResult, sent: list[dict[str, Any]]) -> Verdict:
    error, stranded = result.mass_error(), result.stranded_mass()
    crashes = result.crashes()
    took = sum(c["took_share"] for c in crashes)
    held = sum(c["held_share"] for c in crashes)
    said = (
        f"the {len(crashes)} crashes took {took:.2%} of all taken in (their unsaved readings; "
        f"they held {held:.1%}, what crashes took before undos), {result.restored_mass():.1%} "
        f"restored, {stranded:.2%} stranded on links with the gone"
    )
    if sent:  # the survivors undid the signalled sensors: the running books balance alone
        said += (
            "; a signalled process took its sensors' books with it: those crashes, and what "
            "their sensors read before them, are not counted"
        )
    return Verdict(
        "books error (lost with the killed)", f"{error:.1e} ({said})", error < BOOKS_BOUND
    )


def _rmse(result: EmulatorResult) -> Verdict:
    """The worst surviving map against the fusion centre's, and (to read it by) how much of
    the centre's information the swarm holds (crashes take some, restarts give some back)."""
    true = truth(result.scenario)
    seen = result.centralized_confidence > 0
    alive = result.alive_at_end
    centre = float(metrics.map_rmse(result.centralized, true, seen))
    each = metrics.map_rmse(result.maps[STREAM][alive], true, seen)
    worst = float(each.max()) if alive else 0
    ratio = worst / centre if centre > 0 else math.inf
    share = result.information_share()
    where = _worst_cell(result, alive[int(each.argmax())]) if alive else ""
    return Verdict(
        "worst surviving RMSE / fusion centre's",
        f"{worst:.4f} / {centre:.4f} = {ratio:.3f} (the swarm holds a median {share:.1e} of "
        f"the centre's information per cell{where})",
        ratio <= RMSE_BOUND,
    )


def _worst_cell(result: EmulatorResult, sensor: int) -> str:
    """Where the worst surviving map is furthest from the centre's, to read a failure by:
    its estimate and its z there, the survivors' summed z and the centre's; and how many
    undos were done, and frames dropped as of an incarnation undone (a live sensor undone by
    mistake would show there)."""
    seen = np.flatnonzero(result.centralized_confidence > 0)
    est, z = result.maps[STREAM][sensor, seen], result.confidence[STREAM][sensor, seen]
    k = int(np.argmax(np.abs(np.nan_to_num(est) - result.centralized[seen])))
    swarm_z = float(np.nansum(result.confidence[STREAM][result.alive_at_end][:, seen[k]]))
    return (
        f"; worst: sensor {sensor}, at cell {int(seen[k])} {est[k]:.3g} against the centre's "
        f"{result.centralized[seen[k]]:.3g}, z {z[k]:.3g} there, {swarm_z:.3g} over the "
        f"survivors, {result.centralized_confidence[seen[k]]:.3g} at the centre; undos "
        f"{result.counted('undone')}, frames dropped as of an undone incarnation "
        f"{result.counted('old-incarnation')}"
    )


def _signaller(
    swarm: str, nem: Nemesis, sent: list[dict[str, Any]]
) -> Callable[[str, AccessPlan | None], Coroutine[Any, Any, None]] | None:
    """A `during` that sends the plan's signals to the sensor workers at their ticks, each
    noted in `sent` with the tick and the wall time (from the first tick it saw)."""
    if not nem.signals:
        return None
    groups = split_ids(nem.sensors, 2)

    async def during(endpoint: str, plan_: AccessPlan | None) -> None:
        del plan_
        todo = sorted(nem.signals, key=lambda s: s.at_tick)
        async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
            states = bus.subscribe(Keys(swarm).world_state)
            started: float | None = None
            while todo:
                tick = max(decode(m.payload, WorldState).tick for m in await states.get_batch())
                started = (
                    started if started is not None else time.monotonic() - tick / nem.tick_rate
                )
                while todo and todo[0].at_tick <= tick:
                    s = todo.pop(0)
                    ids = groups[s.batch]
                    wall = time.monotonic() - started
                    sent.append({"tick": tick, "wall": wall, "kind": s.kind.upper(), "what": ""})
                    await _send_signal(swarm, s, f"agents --ids {ids[0]}-{ids[-1]}", sent[-1])

    return during


async def _send_signal(swarm: str, s: Signal, part: str, note: dict[str, Any]) -> None:
    pids = pids_of(swarm, part)[:1]
    if not pids:
        note["what"] = f"no worker found for {part}"
        return
    note["pid"] = pids[0]
    note["what"] = f"{s.kind.upper()} worker {s.batch} ({part}, pid {pids[0]})"
    if s.kind == "sigkill":
        os.kill(pids[0], signal.SIGKILL)
        return
    os.kill(pids[0], signal.SIGSTOP)
    try:
        await asyncio.sleep(s.seconds)
    finally:
        os.kill(pids[0], signal.SIGCONT)
    note["what"] += f" for {s.seconds:g} s, then SIGCONT"


def show(run: NemesisRun, echo: Callable[[str], None]) -> None:
    """The plan, the history and the verdicts, for a terminal."""
    echo(f"nemesis: seed {run.nemesis.seed}, {run.seconds:g} s, {run.nemesis.ticks} ticks")
    echo("history (tick, wall s, what):")
    for h in run.history:
        echo(f"  {h['tick']:6d} {h['wall']:8.2f}  {h['kind']:9} {h['what']}")
    if run.crashes:
        echo(
            "crashes (tick, sensor.incarnation, what it took: its readings since its last "
            "checkpoint, and what it held then, what a crash took before undos; shares of all "
            "taken in):"
        )
    for c in run.crashes:
        echo(
            f"  {c['tick']:6d}  {c['sensor']}.{c['incarnation']:<4d} took {c['took_share']:.3%}"
            f"  held {c['held_share']:.2%}"
        )
    if not run.happened:
        echo("not every planned fault was logged by the world, or a signal was not sent")
    if run.error:
        echo(f"the mission failed: {run.error}")
    for v in run.verdicts:
        verdict = {True: "pass", False: "FAIL", None: "n/a "}[v.passed]
        echo(f"{verdict}  {v.name}: {v.measured}")
    echo("nemesis: " + ("pass" if run.passed else "FAIL"))
