"""Fault-injection checks of the emulated swarm, and the reliability report made from them.

Each check runs a small mission over Zenoh (embedded router on loopback, world, radio and
sensors in worker processes), injects its faults at fixed ticks through admin/fault as
`coopsense fault` would, and measures what happened from the run's own record: the world's log
of faults and of sensors gone and back, the radio's counts, the sensors' counts and books, and
their maps. A check passes only if its fault demonstrably happened *and* its criterion holds;
`tests/cli/reliability/test_checks.py` asserts each one, and `coopsense reliability` writes them all
to docs/RELIABILITY.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import shutil
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.centralized import CentralizedFusion
from coopsense.broker_sim.field import truth
from coopsense.broker_sim.reference import run_reference
from coopsense.broker_sim.sensing import Sensing
from coopsense.cli.mission.flood import flood
from coopsense.cli.mission.orchestrate import EmulatorResult, run_emulated, split_ids
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.cli.reliability.check import RMSE_BOUND, Check
from coopsense.cli.reliability.router import router_restarted
from coopsense.cli.reliability.router_cuts import routers_cut, routers_partition
from coopsense.cli.reliability.routers import routers_chain, routers_chain_realtime, routers_mesh
from coopsense.protocol.access import ADMIN, AccessPlan
from coopsense.protocol.bus import Bus, BusConfig, BusError, Received
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Fault, MapReply, WorldState
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
SENSORS = 10
_RUN_TIMEOUT = 300.0


def scenario(ticks: int, *, realtime: bool = False, **extra: Any) -> Scenario:
    """A small mission of SENSORS sensors (the paper's field and grid), seed 5."""
    base: dict[str, Any] = {
        "seed": 5,
        "ticks": ticks,
        "sensors": {"count": SENSORS},
        "emulator": {"checkpoint_every": 10, "round_timeout": 20, "control_timeout": 20},
    }
    if realtime:
        base["emulator"] |= {"timing": "realtime"}
    for key, value in extra.items():
        base[key] = base.get(key, {}) | value if isinstance(value, dict) else value
    return Scenario.model_validate(base)


def emulate(
    sc: Scenario,
    swarm: str,
    faults: Sequence[Fault] = (),
    snapshots: Sequence[int] = (),
    during: Callable[[str, AccessPlan | None], Coroutine[Any, Any, Any]] | None = None,
    *,
    secure: bool = False,
    timeout: float = _RUN_TIMEOUT,
) -> EmulatorResult:
    run = run_emulated(
        sc,
        procs=2,
        swarm=swarm,
        faults=faults,
        snapshot_ticks=snapshots,
        during=during,
        secure=secure,
    )
    return asyncio.run(asyncio.wait_for(run, timeout))


def stream_rmse(result: EmulatorResult, ids: Sequence[int]) -> FloatArray:
    """RMSE of these sensors' streaming maps, over the cells the swarm observed."""
    seen = result.centralized_confidence > 0
    return metrics.map_rmse(result.maps[STREAM][list(ids)], truth(result.scenario), seen)


def snapshot_maps(replies: list[MapReply], n: int, c: int) -> FloatArray:
    """(n, C) streaming maps from a snapshot; NaN rows for sensors that did not answer."""
    out = np.full((n, c), np.nan)
    for r in replies:
        i = int(r.source.rsplit("/", 1)[-1])
        k = r.variants.index(STREAM)
        out[i] = np.where(r.known[k] > 0, r.estimate[k], np.nan)
    return out


def logged(result: EmulatorResult, kind: str) -> list[dict[str, Any]]:
    return [f for f in result.faults if f["kind"] == kind]


def counted(result: EmulatorResult, prefix: str) -> int:
    return sum(v for c in result.sensor_counts for k, v in c.items() if k.startswith(prefix))


def fusion_of(result: EmulatorResult, ids: Sequence[int]) -> FloatArray:
    """The fusion centre's map over the readings of sensors `ids` only, made again from the
    mission's record (each tick's positions, who was in the mission then) and the seeded
    noise: what those sensors can know together (NaN where they read nothing)."""
    sc = result.scenario
    sensing, centre = Sensing(sc), CentralizedFusion(sc.grid.n_cells)
    quiet_from = mission_ticks(sc) - sc.consensus.quiet_ticks
    chosen = np.zeros(sc.sensors.count, dtype=bool)
    chosen[list(ids)] = True
    for t in range(result.ticks):
        who = np.flatnonzero(chosen & result.alive[t])
        got = sensing.read(result.trajectory[t][who], t, who, sensing=t < quiet_from)
        centre.add(got.cell, got.value, got.variance)
    return centre.estimate()


# -- the checks ---------------------------------------------------------------------------


def kill_a_fifth() -> Check:
    check = Check(
        "kill 20% of the sensors",
        "sensors 2 and 7 of 10 crash-stop at tick 60 of 150 (lockstep)",
        "survivors stay connected; the swarm sees each loss within 1 s, and every survivor "
        "is told of it (the token's going: it sends the killed nothing more); every survivor's "
        "map RMSE at most 1.25x the fault-free run's (same seed), and at most 1.05x that of the "
        "fusion of the survivors' own readings, each map within 1e-4 of the field's range of "
        "that fusion's (RMS, over the cells the survivors read): the killed took their own "
        "readings, and only those",
    )
    sc = scenario(150, consensus={"quiet_ticks": 20})
    killed = [2, 7]
    result = emulate(sc, "rel-kill", [Fault(kind="kill", sensors=killed, at_tick=60)])
    survivors = [i for i in range(SENSORS) if i not in killed]
    clean = run_reference(sc, metrics_every=0)
    seen = clean.centralized_confidence > 0
    base = metrics.map_rmse(clean.maps[STREAM][survivors], truth(sc), seen)
    ratio = stream_rmse(result, survivors) / base
    kept, everyone = fusion_of(result, survivors), fusion_of(result, range(SENSORS))
    read = ~np.isnan(kept)
    true = truth(sc)
    kept_rmse = float(metrics.map_rmse(kept, true, read))
    theirs = metrics.map_rmse(result.maps[STREAM][survivors], true, read) / kept_rmse
    off = np.sqrt(np.nanmean((result.maps[STREAM][survivors][:, read] - kept[read]) ** 2, axis=1))
    spread = float(true.max() - true.min())
    kill_at = logged(result, "kill")[0]["wall"] if logged(result, "kill") else math.nan
    gone = {f["sensors"][0]: f["wall"] for f in logged(result, "gone")}
    noticed = max((gone.get(i, math.inf) - kill_at for i in killed), default=math.inf)
    q = result.trajectory[-1][survivors]
    shape = metrics.formation(q, result.leader[-1], sc.sensors.comm_range, sc.lattice_distance)
    frames = result.radio.sent
    told = sum(int(result.sensor_counts[i].get("neighbours-gone", 0)) for i in survivors)
    check.measured = {
        "alive at the end": len(result.alive_at_end),
        "frames sent by the killed / by a survivor (median)": (
            f"{int(frames[killed].max())} / {int(np.median(frames[survivors]))}"
        ),
        "loss seen after (s)": round(noticed, 3),
        "losses survivors were told of / killed x survivors": (
            f"{told} / {len(killed) * len(survivors)}"
        ),
        "survivors' largest component": shape.largest_component,
        "worst survivor RMSE / fault-free": round(float(ratio.max()), 4),
        "worst survivor RMSE / the survivors' readings' fusion": round(float(theirs.max()), 4),
        "farthest map from that fusion / field range": f"{off.max() / spread:.1e}",
    }
    check.happened = (
        bool(np.allclose(everyone, result.centralized, rtol=1e-9, atol=0, equal_nan=True))
        and result.alive_at_end == survivors
        and sorted(gone) == killed
        and frames[killed].max() < 0.5 * np.median(frames[survivors])
    )
    check.held = noticed <= 1.0 and shape.largest_component == 1.0 and ratio.max() <= RMSE_BOUND
    check.held &= told >= len(killed) * len(survivors)
    check.held &= bool(theirs.max() <= 1.05 and off.max() <= 1e-4 * spread)
    return check


def kill_and_restart() -> Check:
    check = Check(
        "kill and restart",
        "sensor 3 crash-stops at tick 50 and restarts at tick 80 (lockstep, checkpoint every "
        "10 ticks)",
        "the restarted sensor's map is restored from its checkpoint, and within 50 ticks its "
        "map is as good as the others' (RMSE within 1.1x the survivors' median)",
    )
    # the paper's filters run too: their maps are what a checkpoint restores
    sc = scenario(130, consensus={"quiet_ticks": 0, "maps": ["stream", "design2"]})
    faults = [
        Fault(kind="kill", sensors=[3], at_tick=50),
        Fault(kind="restart", sensors=[3], at_tick=80),
    ]
    result = emulate(sc, "rel-restart", faults, snapshots=[49, 85])
    before, after = ({r.source: r for r in result.snapshots.get(t, [])} for t in (49, 85))
    mine = "sensor/3"
    conf = {
        name: float(snap[mine].confidence[snap[mine].variants.index("design2-weighted")].sum())
        if mine in snap
        else 0.0
        for name, snap in (("before", before), ("after", after))
    }
    restored = conf["after"] / conf["before"] if conf["before"] > 0 else 0.0
    others = [i for i in range(SENSORS) if i != 3]
    rmse = stream_rmse(result, range(SENSORS))
    back = float(rmse[3] / np.median(rmse[others]))
    incarnation = result.sensor_counts[3].get("incarnation", 0)
    check.measured = {
        "gone / back logged": f"{len(logged(result, 'gone'))} / {len(logged(result, 'back'))}",
        "restarted incarnation": incarnation,
        "paper-map confidence after restart / before kill": round(restored, 3),
        "its RMSE / survivors' median, 50 ticks on": round(back, 4),
    }
    check.happened = bool(logged(result, "gone")) and bool(logged(result, "back"))
    check.happened &= incarnation == 1
    check.held = restored >= 0.7 and back <= 1.1
    return check


# The degraded rows' bounds. A map is judged against the fault-free reference run of the same
# scenario and seed (lockstep equals it bit for bit), over the cells both runs observed, so that
# a cell only one of them glimpsed at the edge of its sensing range (a single noisy reading)
# does not decide the row: it doubled the 4 ticks/s latency row's RMSE in some runs. Measured
# when the bounds were set (issue 27): the loss rows' worst RMSE is 0.80-0.99x the fault-free
# run's, the latency rows' 0.87-1.00x; a swarm answering 0 everywhere is 4.2-4.3x (loss rows)
# and 1.5x (latency: at tick 100 the flock has not reached the field's peak, so zeros are not
# far off). 1.25x (RMSE_BOUND, the kill rows' bound) passes the first with a fifth to spare and
# fails the second. The RMSE against the truth cannot tell much more (the readings' noise sets
# its floor), so each map is also held to the run's own fusion centre, which fused every
# reading the swarm took: measured at most 6.6e-5 of the field's spread (RMS over the observed
# cells), a swarm of zeros 0.096-0.18; the bound, 1e-2, is 150x the one and a tenth of the
# other.
DEGRADED_CENTRE = 1e-2  # of the field's spread: a map's RMS distance from the fusion centre's
DEGRADED_DISAGREEMENT = 1e-3  # of the field's spread: 5.5x the worst measured (1.8e-4)


def _degraded(name: str, swarm: str, injected: str, sc: Scenario, faults: list[Fault]) -> Check:
    check = Check(
        name,
        injected,
        "no NaN where the swarm observed, no divergence (every map within the field's range "
        f"+- its spread); every sensor's map RMSE at most {RMSE_BOUND}x the fault-free "
        "run's (the reference's, same seed; over the cells both observed) and its RMS "
        f"distance from the run's fusion centre's map at most {DEGRADED_CENTRE:g} of the "
        f"field's spread; disagreement between sensors at most {DEGRADED_DISAGREEMENT:g} of it",
    )
    result = emulate(sc, swarm, faults)
    true = truth(sc)
    seen = result.centralized_confidence > 0
    maps = result.maps[STREAM][:, seen]
    spread = float(true.max() - true.min())
    dropped, delivered = int(result.radio.dropped.sum()), int(result.radio.delivered.sum())
    worst = float(np.nanmax(np.abs(maps))) if maps.size else math.inf
    split = metrics.disagreement(result.maps[STREAM], seen)
    clean = run_reference(sc, metrics_every=0)
    both = seen & (clean.centralized_confidence > 0)
    base = float(metrics.map_rmse(clean.maps[STREAM], true, both).max())
    rmse = float(metrics.map_rmse(result.maps[STREAM], true, both).max())
    off = float(metrics.map_rmse(result.maps[STREAM], result.centralized, seen).max())
    check.measured = {
        "frames dropped": f"{dropped / max(1, dropped + delivered):.1%}",
        "late frames (sensors)": counted(result, "stale-frame"),
        "NaN where observed": int(np.isnan(maps).sum()),
        "largest |map| / field range": round(worst / spread, 3),
        "disagreement / field range": f"{split / spread:.1e}",
        "worst RMSE / fault-free (cells both observed)": (
            f"{rmse:.4f} / {base:.4f} = {rmse / base:.3f}"
        ),
        "farthest map from the fusion centre's / field range": f"{off / spread:.1e}",
    }
    faults_logged = sum(len(logged(result, f.kind)) for f in faults)
    check.happened = faults_logged == len(faults) and (
        dropped > 0.1 * (dropped + delivered) or counted(result, "stale-frame") > 0
    )
    check.held = (
        not np.isnan(maps).any()
        and worst <= float(np.abs(true).max()) + spread
        and rmse <= RMSE_BOUND * base
        and off <= DEGRADED_CENTRE * spread
        and split <= DEGRADED_DISAGREEMENT * spread
    )
    return check


def loss_30() -> Check:
    sc = scenario(120, consensus={"quiet_ticks": 20})
    fault = Fault(kind="loss", loss={"model": "bernoulli", "p": 0.3}, at_tick=20)
    return _degraded("30% loss", "rel-loss30", "Bernoulli 30% from tick 20 of 120", sc, [fault])


def loss_50() -> Check:
    sc = scenario(120, consensus={"quiet_ticks": 20})
    fault = Fault(kind="loss", loss={"model": "bernoulli", "p": 0.5}, at_tick=20)
    return _degraded("50% loss", "rel-loss50", "Bernoulli 50% from tick 20 of 120", sc, [fault])


def bursty_loss() -> Check:
    sc = scenario(120, consensus={"quiet_ticks": 20})
    spec = {"model": "gilbert_elliott", "p_good_to_bad": 0.1, "p_bad_to_good": 0.3}
    fault = Fault(kind="loss", loss=spec, at_tick=20)
    injected = "Gilbert-Elliott (mean loss 25%) from tick 20 of 120"
    return _degraded("bursty loss", "rel-bursty", injected, sc, [fault])


def latency(rate: float = 4.0) -> Check:
    sc = scenario(100, realtime=True, consensus={"quiet_ticks": 20}, emulator={"tick_rate": rate})
    fault = Fault(kind="latency", latency_ms=50, jitter_ms=40, at_tick=20)
    phase = 1000 * 0.9 / (rate * (sc.consensus.iterations + 1))
    injected = (
        f"latency 50 +- 40 ms from tick 20 of 100 (real time, {rate:g} ticks/s: phases of "
        f"{phase:.0f} ms)"
    )
    name = f"latency 50+-40 ms at {rate:g} ticks/s"
    return _degraded(name, f"rel-latency-{rate:g}", injected, sc, [fault])


def latency_fast() -> Check:
    """The same at 10 ticks/s, where a delivery takes several 15 ms phases."""
    return latency(10.0)


def partition_and_heal() -> Check:
    check = Check(
        "partition, then heal",
        "sensors 0-4 and 5-9 cut apart from tick 40 to tick 240, healed then (lockstep, 340 "
        "ticks, sensing off from tick 100 so that agreement can be seen)",
        "each half agrees within itself before the heal, and all agree 100 ticks after it "
        "(disagreement under 1% of the cross-half one before the heal); the books balance "
        "to 1e-9",
    )
    halves = [list(range(5)), list(range(5, SENSORS))]
    sc = scenario(340, consensus={"quiet_ticks": 240})
    faults = [
        Fault(kind="partition", groups=halves, at_tick=40),
        Fault(kind="heal", at_tick=240),
    ]
    result = emulate(sc, "rel-partition", faults, snapshots=[239, 339])
    c = sc.grid.n_cells
    split = snapshot_maps(result.snapshots.get(239, []), SENSORS, c)
    seen = result.centralized_confidence > 0
    within = max(metrics.disagreement(split[h], seen) for h in halves)
    across = metrics.disagreement(split, seen)
    after = metrics.disagreement(result.maps[STREAM], seen)
    books = result.mass_error()
    check.measured = {
        "partition / heal logged": (
            f"{len(logged(result, 'partition'))} / {len(logged(result, 'heal'))}"
        ),
        "frames dropped": int(result.radio.dropped.sum()),
        "within-half disagreement before heal": f"{within:.1e}",
        "cross-half disagreement before heal": f"{across:.3f}",
        "disagreement 100 ticks after heal": f"{after:.1e}",
        "books error": f"{books:.1e}",
    }
    check.happened = (
        len(logged(result, "partition")) == 1
        and len(logged(result, "heal")) == 1
        and int(result.radio.dropped.sum()) > 0
    )
    check.held = within < across / 100 and after < across / 100 and books < 1e-9
    return check


# the pause check's mission: long enough that the sensor comes back with _CATCH_UP_TICKS
# left on a machine twice as fast as ours (3 s is about 115 ticks here)
_PAUSE_TICKS = 400
_CATCH_UP_TICKS = 100


def pause() -> Check:
    check = Check(
        "pause",
        f"sensor 4 frozen for 3 s from tick 30 of {_PAUSE_TICKS} (its token is withdrawn, as "
        "a lapsed lease would take it; lockstep)",
        "declared dead within 1 s; back after the pause; what queued meanwhile is dropped, "
        "not replayed (it counts messages dropped; of the frames the radio delivered to it, "
        "fewer reached its filters, while every other sensor took in all of its own; it "
        "counts no stale tick, bundle or frame, which a replayed queue would bring: in "
        "lockstep nothing else comes late); its final map as good as the others' (RMSE within "
        "1.1x their median)",
    )
    sc = scenario(_PAUSE_TICKS, consensus={"quiet_ticks": 20})
    result = emulate(sc, "rel-pause", [Fault(kind="pause", sensors=[4], seconds=3.0, at_tick=30)])
    pause_at = logged(result, "pause")[0]["wall"] if logged(result, "pause") else math.nan
    gone = [f["wall"] for f in logged(result, "gone")]
    back = [f["wall"] for f in logged(result, "back")]
    rmse = stream_rmse(result, range(SENSORS))
    others = [i for i in range(SENSORS) if i != 4]
    ratio = float(rmse[4] / np.median(rmse[others]))
    mine = result.sensor_counts[4]
    dropped = mine.get("dropped-while-paused", 0)
    untaken = [
        int(result.radio.delivered[i]) - c.get("frames-in", 0)
        for i, c in enumerate(result.sensor_counts)
    ]
    stale = sum(v for k, v in mine.items() if k.startswith("stale-"))
    ticks_after = sc.ticks - logged(result, "back")[0]["tick"] if back else 0
    check.measured = {
        "declared dead after (s)": round(gone[0] - pause_at, 3) if gone else "never",
        "back after (s)": round(back[0] - pause_at, 3) if back else "never",
        "ticks left after its return": ticks_after,
        "messages dropped while paused": dropped,
        "frames delivered to it it never took in / to the others": (
            f"{untaken[4]} / {sum(untaken) - untaken[4]}"
        ),
        "stale ticks, bundles and frames it counted": stale,
        "its RMSE / others' median": round(ratio, 4),
    }
    # its map can only be judged if it had ticks left to catch up in: lockstep runs as fast
    # as the machine, so the 3 s freeze spans a machine-dependent number of ticks
    check.happened = (
        bool(gone)
        and ticks_after >= _CATCH_UP_TICKS
        and result.sensor_counts[4].get("resyncs", 0) > 0
    )
    check.held = (
        bool(gone) and gone[0] - pause_at <= 1.0 and bool(back) and back[0] - pause_at >= 2.5
    )
    check.held &= ratio <= 1.1
    check.held &= dropped > 0 and untaken[4] > 0 and sum(untaken) == untaken[4] and stale == 0
    return check


# -- real signals to a sensor worker: the OS kills it, or the machine freezes it -----------

_BATCH = list(range(5, SENSORS))  # the second of the two sensor workers (split_ids(10, 2))
_SIGNAL_AT_TICK = 60
_FREEZE_LEASE = 2.0  # seconds: the swarm's lease in the freeze check
_FREEZE_TICKS = 900


def pids_of(swarm: str, part: str) -> list[int]:
    """The pids of this mission's worker processes running `part` (a pgrep pattern)."""
    pgrep = shutil.which("pgrep")
    if pgrep is None:
        return []
    done = subprocess.run(  # noqa: S603 - pgrep with our own pattern
        [pgrep, "-f", "--", f"-m coopsense {part} .*--swarm {swarm}"],
        capture_output=True,
        text=True,
        check=False,
    )
    return [int(pid) for pid in done.stdout.split()]


_BATCH_PART = f"agents --ids {_BATCH[0]}-{_BATCH[-1]}"


def _signal_at_tick(
    swarm: str,
    part: str,
    tick: int,
    send: Callable[[int], Coroutine[Any, Any, None]],
    sent: list[int],
) -> Callable[[str, AccessPlan | None], Coroutine[Any, Any, None]]:
    """A `during` that, once the world is at `tick`, hands the pid of the worker running
    `part` (a pgrep pattern, see `pids_of`) to `send`."""

    async def during(endpoint: str, plan: AccessPlan | None) -> None:
        del plan
        async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
            states = bus.subscribe(Keys(swarm).world_state)
            while max(decode(m.payload, WorldState).tick for m in await states.get_batch()) < tick:
                pass
            for pid in pids_of(swarm, part)[:1]:
                sent.append(pid)
                await send(pid)

    return during


def _rejoined(result: EmulatorResult) -> tuple[list[int], list[int], float]:
    """The batch's sensors logged gone and back, and their map RMSE over the others' median."""
    gone = sorted({i for f in logged(result, "gone") for i in f["sensors"] if i in _BATCH})
    back = sorted({i for f in logged(result, "back") for i in f["sensors"] if i in _BATCH})
    rmse = stream_rmse(result, range(SENSORS))
    others = [i for i in range(SENSORS) if i not in _BATCH]
    return gone, back, float(np.nanmax(rmse[_BATCH]) / np.median(rmse[others]))


def sigkill_a_worker(*, realtime: bool = False) -> Check:
    how = "real time, 4 ticks/s" if realtime else "lockstep"
    check = Check(
        "SIGKILL a sensor process" + (" (real time)" if realtime else ""),
        f"the process running sensors 5-9 of 10 is sent SIGKILL at tick {_SIGNAL_AT_TICK} of "
        f"300 (coopsense run's supervisor; {how})",
        "the supervisor starts it again; its sensors are declared gone, then rejoin from "
        "their checkpoints; every one's final map RMSE at most 1.25x the others' median",
    )
    sent: list[int] = []

    async def kill(pid: int) -> None:
        os.kill(pid, signal.SIGKILL)

    timing = {"emulator": {"tick_rate": 4.0}} if realtime else {}
    sc = scenario(300, realtime=realtime, consensus={"quiet_ticks": 20}, **timing)
    swarm = "rel-sigkill-rt" if realtime else "rel-sigkill"
    result = emulate(
        sc, swarm, during=_signal_at_tick(swarm, _BATCH_PART, _SIGNAL_AT_TICK, kill, sent)
    )
    gone, back, ratio = _rejoined(result)
    restarts = sum(result.restarts.values())
    check.measured = {
        "SIGKILL sent": bool(sent),
        "workers started again": restarts,
        "sensors gone / back": f"{len(gone)} / {len(back)}",
        "worst rejoined RMSE / others' median": round(ratio, 4),
    }
    check.happened = bool(sent) and restarts >= 1
    check.held = gone == back == _BATCH and ratio <= RMSE_BOUND
    return check


def sigkill_a_worker_realtime() -> Check:
    """The same in real time: the swarm does not wait while the worker starts again."""
    return sigkill_a_worker(realtime=True)


def sigstop_a_worker() -> Check:
    freeze = 3 * _FREEZE_LEASE
    check = Check(
        "SIGSTOP, then SIGCONT, a sensor process",
        f"the process running sensors 5-9 of 10 is frozen (SIGSTOP) at tick {_SIGNAL_AT_TICK} "
        f"of {_FREEZE_TICKS} for {freeze:g} s, 3 leases of {_FREEZE_LEASE:g} s, then continued "
        "(lockstep)",
        "its sensors are declared gone while it is frozen; after SIGCONT it starts again in "
        "place (the supervisor starts nothing) and they rejoin from their checkpoints (each "
        "a newer incarnation, the swarm's mass restored from checkpoints above 0); nothing "
        "of the frozen state replayed (each runs only the ticks from its rejoin on, and "
        "counts no stale tick, bundle or frame; no other sensor counts a frame of an old "
        f"incarnation); every one's final map RMSE at most {RMSE_BOUND}x the others' median",
    )
    sent: list[int] = []
    declared: list[float] = []
    swarm = "rel-sigstop"

    async def freeze_for(pid: int) -> None:
        os.kill(pid, signal.SIGSTOP)
        started = time.monotonic()
        try:
            await asyncio.sleep(freeze)
        finally:
            os.kill(pid, signal.SIGCONT)
        declared.append(time.monotonic() - started)

    # long enough to come back with ticks to spare: lockstep runs as fast as the machine, and
    # starting a process again takes seconds
    sc = scenario(_FREEZE_TICKS, consensus={"quiet_ticks": 20}, emulator={"lease": _FREEZE_LEASE})
    result = emulate(
        sc, swarm, during=_signal_at_tick(swarm, _BATCH_PART, _SIGNAL_AT_TICK, freeze_for, sent)
    )
    gone, back, ratio = _rejoined(result)
    counts = result.sensor_counts
    incarnations = [counts[i].get("incarnation", 0) for i in _BATCH]
    fresh = [counts[i].get("ticks", 0) + counts[i].get("incarnation", 0) for i in _BATCH]
    stale = sum(v for i in _BATCH for k, v in counts[i].items() if k.startswith("stale-"))
    old = sum(c.get("old-incarnation", 0) for i, c in enumerate(counts) if i not in _BATCH)
    restarts = sum(result.restarts.values())
    check.measured = {
        "frozen for (s)": round(declared[0], 2) if declared else "never",
        "sensors gone / back": f"{len(gone)} / {len(back)}",
        "workers started again by the supervisor": restarts,
        "the batch's incarnations at the end": _show_values(incarnations),
        "mass restored from checkpoints (of the swarm's)": f"{result.restored_mass():.1%}",
        "ticks run + incarnation, per sensor of the batch": _show_values(fresh),
        "stale ticks, bundles and frames counted by the batch": stale,
        "old-incarnation frames counted by the others": old,
        "worst rejoined RMSE / others' median": round(ratio, 4),
    }
    check.happened = bool(declared)
    check.held = gone == back == _BATCH and ratio <= RMSE_BOUND and restarts == 0
    check.held &= min(incarnations) > _SIGNAL_AT_TICK and result.restored_mass() > 0
    check.held &= fresh == [sc.ticks] * len(_BATCH) and stale == 0 and old == 0
    return check


def _show_values(values: Sequence[int]) -> str:
    """A list of counts as a row shows it: one figure if they are all the same."""
    return str(values[0]) if len(set(values)) == 1 else ", ".join(map(str, values))


def world_killed() -> Check:
    check = Check(
        "SIGKILL the world",
        f"the world's process (world, radio, fusion centre) is sent SIGKILL at tick "
        f"{_SIGNAL_AT_TICK} of 300 (coopsense run; lockstep)",
        "the mission ends with an error that names the world, and no process of it is left "
        "running (the world is not restarted: the mission's state is its own)",
    )
    swarm = "rel-world"
    sent: list[int] = []

    async def kill(pid: int) -> None:
        os.kill(pid, signal.SIGKILL)

    during = _signal_at_tick(swarm, "world", _SIGNAL_AT_TICK, kill, sent)
    said = ""
    try:
        emulate(scenario(300), swarm, during=during)
    except MissionFailedError as err:
        said = str(err)
    deadline = time.monotonic() + 10
    while pids_of(swarm, "(world|agents)") and time.monotonic() < deadline:
        time.sleep(0.1)
    left = pids_of(swarm, "(world|agents)")
    check.measured = {"the run said": said or "(no error)", "processes left": len(left)}
    check.happened = bool(sent)
    check.held = "world" in said and not left
    return check


def bad_traffic() -> Check:
    count = 10_000
    check = Check(
        "bad traffic",
        f"{count} malformed, truncated, NaN, wrong-version, wrong-kind and impersonating "
        "frames (and 3 over 16 MiB) on the radio's and the sensors' keys during a mission "
        "(lockstep)",
        "every one rejected and counted; no part dies; the maps equal the reference "
        "simulation's bit for bit, as without them",
    )
    sc = scenario(400)  # the flood (about 3 s) ends well inside it; see strangers()
    sent: Counter[str] = Counter()
    finished = []

    async def attack(endpoint: str, _: AccessPlan | None) -> None:
        await flood(endpoint, "rel-flood", split_ids(SENSORS, 2), count, sent, rate=4000.0)
        finished.append(True)

    result = emulate(sc, "rel-flood", during=attack)
    ref = run_reference(sc, metrics_every=0)
    same = all(np.array_equal(result.maps[v], ref.maps[v], equal_nan=True) for v in ref.maps)
    # a sensor's own frame said again (lockstep's resend after a second of silence, which
    # the flood's load can bring) is dropped by the radio's model as a duplicate or answered
    # with the delivery again: counted apart, as no bad frame can be either
    resent = sum(n for why, n in result.radio.rejected.items() if why in _SAID_AGAIN)
    at_radio = sum(result.radio.rejected.values()) - resent
    at_sensors = counted(result, "rejected-") + sum(sum(h.rejected.values()) for h in result.hosts)
    total_sent = sum(sent.values())
    check.measured = {
        "bad frames sent": total_sent,
        "rejected at the radio": at_radio,
        "rejected at the sensor hosts": at_sensors,
        "good frames said again and dropped as duplicates": resent,
        "maps equal to the reference": same,
    }
    check.happened = bool(finished) and total_sent >= count
    check.held = at_radio + at_sensors == total_sent and same
    return check


_SAID_AGAIN = ("duplicate-frame", "redelivered")  # broker_sim/radio_model.py `on_frame`


def strangers() -> Check:
    check = Check(
        "strangers and forgers",
        "a swarm behind TLS, user/password and ACL rules (lockstep); during the mission a "
        "session without credentials, one with a wrong password, one that does not trust the "
        "router's certificate, and sensor batch 0's own user "
        "forging frames and controls of batch 1's sensors and listening to their traffic",
        "the strangers cannot connect; nothing forged reaches anyone (no frame counted, "
        "accepted or rejected, the maps equal the reference's bit for bit); nothing is heard",
    )
    # long enough for the intrusion (about 5 s) to end well inside the mission: lockstep runs
    # as fast as the machine (about 30 ticks/s here), and the intruder is stopped at its end
    sc = scenario(400)
    tries: Counter[str] = Counter()
    heard: list[str] = []

    async def intrude(endpoint: str, plan: AccessPlan | None) -> None:
        assert plan is not None
        await _world_at(endpoint, plan, "rel-acl", _INTRUDE_AT_TICK)  # the mission under way
        await _knock(endpoint, plan, tries)
        await _forge(endpoint, plan, tries, heard)

    result = emulate(sc, "rel-acl", during=intrude, secure=True)
    ref = run_reference(sc, metrics_every=0)
    same = all(np.array_equal(result.maps[v], ref.maps[v], equal_nan=True) for v in ref.maps)
    counted_anywhere = (
        sum(result.radio.rejected.values())
        + counted(result, "rejected-")
        + sum(sum(h.rejected.values()) for h in result.hosts)
    )
    check.measured = {
        **dict(tries),
        "forged frames counted anywhere": counted_anywhere,
        "samples overheard": len(heard),
        "maps equal to the reference": same,
    }
    check.happened = (
        tries["forged"] == 600
        and tries["no credentials: refused"] + tries["no credentials: connected"] == 1
        and tries["its own host's deliveries heard after the forgeries (the control)"] >= _OWN
    )
    check.held = (
        tries["no credentials: refused"] == 1
        and tries["wrong password: refused"] == 1
        and tries["no trust in the router's certificate: refused"] == 1
        and counted_anywhere == 0
        and not heard
        and same
    )
    return check


async def _knock(endpoint: str, plan: AccessPlan, tries: Counter[str]) -> None:
    """The strangers try to connect: without credentials, with a wrong password, without
    trusting the router's certificate; each counts in `tries` as connected or refused."""
    tls = {"overrides": plan.client_settings}
    strangers: list[tuple[str, dict[str, Any]]] = [
        ("no credentials", tls),
        ("wrong password", {**tls, **_wrong(plan)}),
        ("no trust in the router's certificate", _batch0(plan)),
    ]
    for name, login in strangers:
        try:
            async with await Bus.open(BusConfig(mode="client", connect=[endpoint], **login)):
                tries[f"{name}: connected"] += 1
        except BusError:
            tries[f"{name}: refused"] += 1


_INTRUDE_AT_TICK = 20  # the intrusion starts once the world is there: the mission under way
_OWN = 10  # the control: its own host's deliveries heard after the forgeries, at least


async def _world_at(endpoint: str, plan: AccessPlan, swarm: str, tick: int) -> None:
    """Wait (as the operator, who may hear the world's states) for the world at `tick`."""
    admin = {"user": ADMIN, "password": plan.passwords[ADMIN], "overrides": plan.client_settings}
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint], **admin)) as bus:
        states = bus.subscribe(Keys(swarm).world_state)
        while max(decode(m.payload, WorldState).tick for m in await states.get_batch()) < tick:
            pass


async def _forge(endpoint: str, plan: AccessPlan, tries: Counter[str], heard: list[str]) -> None:
    """Sensor batch 0's own user forges frames and controls of batch 1's sensors and listens to
    their traffic: the forgeries count in `tries`, what it hears of them goes to `heard`. The
    same subscription also hears its own host's deliveries from the radio (a key it forges
    nothing on: a session hears its own puts without the router): it goes on until _OWN of
    those have come after the forgeries, each round the radio also delivered to batch 1, so
    that an empty `heard` shows that nothing came, not that nothing could."""
    # sensor batch 0 runs sensors 0-4 (host 0-4); the forgeries are for batch 1's host 5-9
    login = {"overrides": plan.client_settings, **_batch0(plan)}
    keys = Keys("rel-acl")
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint], **login)) as bus:
        ears = bus.subscribe(keys.rx("5-9"))
        bus.subscribe(keys.tick("5-9"), into=ears)
        bus.subscribe(keys.rx("0-4"), into=ears)  # the control: its own host's deliveries
        for k in range(200):
            bus.put(keys.tx("5-9"), b"forged frame %d" % k)
            bus.put(keys.control("5-9"), b"forged control %d" % k)
            bus.put(keys.tick("0-4"), b"forged tick %d" % k)  # its own host, the world's key
            tries["forged"] += 3
            await asyncio.sleep(0.005)
        own = "its own host's deliveries heard after the forgeries (the control)"

        def overheard(item: Received) -> bool:
            return item.key != keys.rx("0-4")

        heard.extend(item.key for item in ears.get_nowait_all() if overheard(item))
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(10.0):
                while tries[own] < _OWN:
                    for item in await ears.get_batch():
                        if overheard(item):
                            heard.append(item.key)
                        else:
                            tries[own] += 1


def _batch0(plan: AccessPlan) -> dict[str, str]:
    return {"user": "sensors-0", "password": plan.passwords["sensors-0"]}


def _wrong(plan: AccessPlan) -> dict[str, str]:
    return {"user": "sensors-0", "password": plan.passwords["sensors-0"] + "x"}


def router_restart() -> Check:
    """The router SIGKILLed at tick 100 of 600 and back 3 s later (cli/reliability/router)."""
    return router_restarted(scenario(600), "rel-router", kill_at=100, gap=3.0)


def router_restart_realtime() -> Check:
    """The same in real time at 4 ticks/s: tick 80 of 240, sensing off for the last 40."""
    sc = scenario(240, realtime=True, consensus={"quiet_ticks": 40}, emulator={"tick_rate": 4.0})
    return router_restarted(sc, "rel-router-rt", kill_at=80, gap=3.0)


ALL: dict[str, Callable[[], Check]] = {
    "kill": kill_a_fifth,
    "restart": kill_and_restart,
    "loss30": loss_30,
    "loss50": loss_50,
    "bursty": bursty_loss,
    "latency": latency,
    "latency10": latency_fast,
    "partition": partition_and_heal,
    "pause": pause,
    "sigkill": sigkill_a_worker,
    "sigkill-rt": sigkill_a_worker_realtime,
    "sigstop": sigstop_a_worker,
    "world": world_killed,
    "router": router_restart,
    "router-rt": router_restart_realtime,
    "routers-chain": routers_chain,
    "routers-chain-rt": routers_chain_realtime,
    "routers-mesh": routers_mesh,
    "routers-cut": routers_cut,
    "routers-partition": routers_partition,
    "flood": bad_traffic,
    "acl": strangers,
}


def report(checks: list[Check]) -> str:
    """docs/RELIABILITY.md: one row per check."""
    return "\n".join([*_HEADER, *(_row(c) for c in checks)]) + "\n"


_HEADER = [
    "# Reliability report",
    "",
    "Generated by `coopsense reliability` (cli/reliability/checks.py); the same checks run as",
    "`tests/cli/reliability/` (all but the 10 ticks/s latency row, measured here only: real",
    "time at 15 ms phases is the most sensitive to the machine's load, and a test must not",
    "fail for a busy machine; and the real-time SIGKILL row, 75 s of real time, which CI's",
    "time goes to the lockstep one for). Each mission runs over Zenoh, with 10 sensors on",
    "loopback (the rows of several routers: 6, in network namespaces; the row says so); a",
    "check passes only if its fault demonstrably",
    "happened and its criterion held; a row of several runs (`--runs N`) passes only if every",
    "run did. A nemesis row comes from `coopsense reliability --nemesis SECONDS --seed S",
    "--report`: one real-time mission under random faults; the history it printed (every",
    "fault and every sensor gone and back, by tick and wall time) is in docs/nemesis/.",
    "",
    "| scenario | injected | criterion | measured | result |",
    "|---|---|---|---|---|",
]


def _row(c: Check) -> str:
    measured = "; ".join(f"{k}: {v}" for k, v in c.measured.items())
    verdict = "pass" if c.passed else ("fault not seen" if not c.happened else "FAIL")
    cells = [_cell(x) for x in (c.name, c.injected, c.criterion, measured, verdict)]
    return f"| {' | '.join(cells)} |"


def run_check(name: str, runs: int = 1, progress: Callable[[Check], None] | None = None) -> Check:
    """Check `name`, `runs` times over, as one row (`combined`); each run shown to `progress`
    as it ends. A mission that fails outright is a failed run, not a crash."""
    done = []
    for _ in range(runs):
        try:
            done.append(ALL[name]())
        except Exception as err:  # noqa: BLE001 - the report must show every check's verdict
            done.append(Check(name, "(did not run to the end)", "-", {"error": repr(err)[:300]}))
        if progress is not None:
            progress(done[-1])
    return combined(done)


def combined(runs: Sequence[Check]) -> Check:
    """Runs of one check as one row: it passes only if every run passed; what it shows
    measured is the first failed run's (the last run's if none failed), after how many
    runs passed."""
    if len(runs) == 1:
        return runs[0]
    shown = next((c for c in runs if not c.passed), runs[-1])
    passed = sum(1 for c in runs if c.passed)
    row = Check(
        shown.name,
        f"{shown.injected}; {len(runs)} runs",
        shown.criterion,
        {"runs passed": f"{passed} of {len(runs)}", **shown.measured},
    )
    row.happened = all(c.happened for c in runs)
    row.held = all(c.held for c in runs)
    return row


def merged(old: str, checks: Sequence[Check]) -> str:
    """The report with `checks`' rows in place of `old`'s rows of the same scenario; the
    rows of checks not run again (and the nemesis rows) stay where they were, and a new
    scenario's row goes before the first nemesis row."""
    rows = [line for line in old.splitlines() if line.startswith("| ") and line != _HEADER[-2]]
    fresh = {c.name: _row(c) for c in checks}
    names = [_name_of(line) for line in rows]
    out = [fresh.pop(n, line) for n, line in zip(names, rows, strict=True)]
    nemesis = next((k for k, n in enumerate(names) if n.startswith("nemesis")), len(out))
    out[nemesis:nemesis] = list(fresh.values())
    return "\n".join([*_HEADER, *out]) + "\n"


def _name_of(row: str) -> str:
    """A row's scenario: its first cell."""
    return row[2:].split(" | ", 1)[0]


def _cell(text: str) -> str:
    """A table cell: a pipe in it would end the cell."""
    return text.replace("|", "\\|")


def append_row(out: Path, check: Check) -> None:
    """Add `check`'s row to the report at `out`, after its table's last row, keeping the rest
    (a new report with that one row if there is none)."""
    text = out.read_text() if out.exists() else ""
    row = report([check]).rstrip("\n").rsplit("\n", 1)[-1]
    lines = text.rstrip("\n").split("\n")
    rows = [k for k, line in enumerate(lines) if line.startswith("|")]
    if not rows:
        text = report([check])
    else:
        lines.insert(rows[-1] + 1, row)
        text = "\n".join(lines) + "\n"
    tmp = out.with_suffix(".tmp")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(text)
    tmp.replace(out)


def write_report(
    names: Sequence[str],
    out: Path,
    progress: Callable[[Check], None] | None = None,
    runs: int = 1,
) -> list[Check]:
    """Run the checks `names` (each `runs` times) and write their rows into the report at
    `out` (`merged`: the other rows stay). Returns the rows."""
    checks = [run_check(name, runs, progress) for name in names]
    text = merged(out.read_text() if out.exists() else "", checks)
    tmp = out.with_suffix(".tmp")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(text)
    tmp.replace(out)
    return checks
