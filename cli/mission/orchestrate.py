"""Run a whole emulated mission from one process: router, parts in workers, results back.

`run_emulated` starts an embedded router on a free loopback port, the world (with radio and
fusion centre; in real time the radio apart) in one worker process and the sensors spread over
`procs` worker processes -
each started as the same `coopsense world` / `coopsense agents` command a user would type on
another machine - follows the world's ticks, then fetches every sensor's maps, the centralized
map, the world's history and the radio's counts over Zenoh, and stops everything. No child is
left behind: on any failure or interrupt the workers get a Stop, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM, scenario_maps
from coopsense.agents.stream_books import (
    lost_mass,
    restored_mass,
    stranded_mass,
    swarm_mass_error,
    taken_in,
)
from coopsense.cli.mission.secrets import make_tls, write_users
from coopsense.cli.mission.stops import MissionStoppedError, stop_in, stop_within
from coopsense.cli.mission.supervisor import (
    MissionFailedError,
    RestartIntensity,
    Supervisor,
    tail,
)
from coopsense.protocol.access import ADMIN, BROKER, AccessPlan, router_settings
from coopsense.protocol.bus import (
    Bus,
    BusConfig,
    Inbox,
    Received,
    Router,
    free_tcp_endpoint,
    local_endpoint,
)
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.fault_schedule import FaultSchedule
from coopsense.protocol.keys import DEFAULT_SWARM, Keys
from coopsense.protocol.messages import (
    Fault,
    HistoryReply,
    HostStats,
    MapReply,
    Message,
    RadioStats,
    Recorded,
    Stop,
    WorldState,
)
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
_QUERY_TIMEOUT = 10.0
_RECORD_TIMEOUT = 3 * _QUERY_TIMEOUT  # the recorder asks what `collect` asks, then writes
_STOP_HEARD_WITHIN = 1.0  # s: a worker that ended at a Stop may be seen before its Stop is
_TAIL_BYTES = 16384  # of a failed worker's log read back for its last lines


@dataclass
class EmulatorResult:
    """What an emulated mission returns. Maps are (n, C), NaN where a sensor knows nothing."""

    scenario: Scenario
    ticks: int
    maps: dict[str, FloatArray]
    confidence: dict[str, FloatArray]
    centralized: FloatArray
    centralized_confidence: FloatArray
    trajectory: FloatArray
    leader: FloatArray
    late: NDArray[np.int64]
    alive: NDArray[np.bool_]  # (ticks, n): in the mission during each tick (HistoryReply)
    radio: RadioStats
    wall_seconds: float
    procs: int
    sensor_counts: list[dict[str, int]] = field(default_factory=list)
    sensor_books: list[dict[str, float]] = field(default_factory=list)
    snapshots: dict[int, list[MapReply]] = field(default_factory=dict)  # by tick
    faults: list[dict[str, Any]] = field(default_factory=list)  # as the world logged them
    alive_at_end: list[int] = field(default_factory=list)
    sensor_links: dict[int, dict[str, Any]] = field(default_factory=dict)
    world_bytes: int = 0  # payload bytes the world published (ticks, states, readings)
    hosts: list[HostStats] = field(default_factory=list)  # each sensor host's counts
    restarts: dict[str, int] = field(default_factory=dict)  # workers started again, by name

    def mass_error(self) -> float:
        """The streaming filter's swarm-wide books (`stream_books.swarm_mass_error`), the books
        of the sensors killed (`HostStats.crashed`) counted, their own readings as lost."""
        return swarm_mass_error(self.running_books(), self.sensor_links, self.crashed_books())

    def running_books(self) -> dict[int, dict[str, float]]:
        """Sensor -> its streaming books at the end, for the sensors that answered."""
        return {i: b for i, b in enumerate(self.sensor_books) if b}

    def crashed_books(self) -> list[tuple[int, dict[str, float], dict[str, Any]]]:
        """(sensor, books, link books) of every sensor killed in the mission, at its crash."""
        return [
            (int(c["sensor"]), c["books"], c["links"])
            for h in self.hosts
            for c in h.crashed
            if c["books"]
        ]

    def lost_mass(self) -> float:
        """The own readings the killed sensors had at their crash (all a crash takes once every
        survivor undid it), as a share of what the swarm took in (`stream_books.lost_mass`)."""
        return lost_mass(self.running_books(), self.crashed_books())

    def crashes(self) -> list[dict[str, Any]]:
        """Every crash the books saw (a kill: a signalled process takes its books with it):
        what it took, its own readings since its last checkpoint, against what it held then
        (what a crash took before undos), as information (z) and as shares of all the swarm
        took in."""
        crashed = self.crashed_books()
        total = taken_in(self.running_books(), crashed) or 1.0
        out = []
        for h in self.hosts:
            for c in h.crashed:
                b = c["books"]
                if not b:
                    continue
                took = b.get("own_z", 0.0) - b.get("saved_z", 0.0)
                out.append(
                    {
                        "sensor": int(c["sensor"]),
                        "incarnation": int(c["incarnation"]),
                        "tick": int(c["tick"]),
                        "took_z": took,
                        "held_z": b["held_z"],
                        "took_share": took / total,
                        "held_share": b["held_z"] / total,
                    }
                )
        return out

    def information_share(self) -> float:
        """The median, over the cells the fusion centre observed, of the information (z) the
        sensors in the mission at the end hold together, as a share of the centre's."""
        seen = self.centralized_confidence > 0
        conf = self.confidence.get(STREAM)
        if conf is None or not seen.any() or not self.alive_at_end:
            return 0.0
        held = conf[self.alive_at_end].sum(axis=0)[seen] / self.centralized_confidence[seen]
        return float(np.median(held))

    def stranded_mass(self) -> float:
        """What running sensors still have on links with a sensor gone (not undone yet), as
        a share of what the swarm took in (`stream_books.stranded_mass`)."""
        return stranded_mass(self.running_books(), self.sensor_links, self.crashed_books())

    def restored_mass(self) -> float:
        """The own readings restarted sensors took back from their checkpoints, as a share of
        what the swarm took in (`stream_books.restored_mass`)."""
        return restored_mass(self.running_books(), self.crashed_books())

    @property
    def ticks_per_second(self) -> float:
        return self.ticks / self.wall_seconds if self.wall_seconds > 0 else 0.0

    def counted(self, key: str) -> int:
        """A sensor counter summed over the sensors that answered at the end."""
        return sum(int(c.get(key, 0)) for c in self.sensor_counts)

    def realtime(self) -> dict[str, float]:
        """How far real time held: the share of frames that came too late for their round,
        of phases that ended over half a phase late (a process too busy), of ticks sensors
        skipped to catch up. All 0 in lockstep."""
        late, fresh = self.counted("stale-frame"), self.counted("frames-in")
        sensors = sum(1 for c in self.sensor_counts if c)
        ticks = max(1, sensors * self.ticks)
        phases = ticks * (self.scenario.consensus.iterations + 1)
        return {
            "late_frame_fraction": late / max(1, late + fresh),
            "phase_overrun_fraction": self.counted("phase-overrun") / phases,
            "skipped_tick_fraction": self.counted("skipped-ticks") / ticks,
        }

    def traffic(self) -> dict[str, float]:
        """Payload bytes every part published (ticks, controls, frames, bundles, states,
        readings), and the frames sensors sent, per tick."""
        sensors = sum(h.published_bytes for h in self.hosts)
        total = self.world_bytes + self.radio.published_bytes + sensors
        ticks = max(1, self.ticks)
        return {
            "bytes_per_tick": total / ticks,
            "sensor_bytes_per_tick": sensors / ticks,  # frames, beacons, controls
            "radio_bytes_per_tick": self.radio.published_bytes / ticks,  # its deliveries
            "world_bytes_per_tick": self.world_bytes / ticks,
            "frames_per_tick": self.counted("frames-out") / ticks,
        }

    def budget(self) -> dict[str, Any]:
        """The stream filter's frame budget and the frames it shaped (`consensus.frame_bytes`,
        DESIGN.md §3.7): cut to it, and over it by what a frame cannot cut."""
        return {
            "frame_bytes": self.scenario.consensus.frame_bytes,
            "frames_cut": int(sum(b.get("cut", 0.0) for b in self.sensor_books)),
            "frames_over_budget": int(sum(b.get("over_budget", 0.0) for b in self.sensor_books)),
        }


def default_procs() -> int:
    """Sensor processes when not told: the cores this process may run on that the world and
    the radio leave (one each), at least one."""
    return max(1, len(os.sched_getaffinity(0)) - 2)


def split_ids(n: int, procs: int) -> list[list[int]]:
    """Sensor ids spread as evenly as possible over `procs` processes (none empty)."""
    procs = max(1, min(procs, n))
    return [list(chunk) for chunk in np.array_split(np.arange(n), procs)]


def _spawn(
    args: list[str], log_dir: Path, name: str, password: str | None = None
) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if password is not None:  # by the environment: a command line is visible to everyone
        env["COOPSENSE_PASSWORD"] = password
    # appended to: a worker started again keeps the log of the one that died
    with (log_dir / f"{name}.log").open("ab") as log:  # the child keeps its own descriptor
        return subprocess.Popen(  # noqa: S603 - our own interpreter running our own CLI
            [sys.executable, "-m", "coopsense", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,  # our Ctrl-C reaches us; we stop the workers ourselves
        )


def _reap(workers: dict[str, subprocess.Popen[bytes]], grace: float) -> dict[str, int]:
    """Wait for the workers to exit, then terminate, then kill. Returns their exit codes."""
    deadline = time.monotonic() + grace
    for sig_step in ("wait", "terminate", "kill"):
        for proc in workers.values():
            if proc.poll() is None:
                if sig_step == "terminate":
                    proc.terminate()
                elif sig_step == "kill":
                    proc.kill()
        for proc in workers.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if all(p.poll() is not None for p in workers.values()):
            break
        deadline = time.monotonic() + 3.0
    return {name: p.returncode for name, p in workers.items()}


async def _fetch_maps(
    bus: Bus, keys: Keys, ids: Sequence[int], last_tick: int
) -> dict[int, MapReply]:
    """The maps of sensors `ids` (those alive at the end) once each has finished the last
    tick (bounded retries)."""
    deadline = time.monotonic() + _QUERY_TIMEOUT
    got: dict[int, MapReply] = {}
    while len(got) < len(ids) and time.monotonic() < deadline:
        for reply in await bus.get(keys.agent_map("*"), timeout=_QUERY_TIMEOUT):
            msg = decode(reply.payload, MapReply)
            ident = keys.sensor_of(reply.key)
            if msg.tick >= last_tick and ident in ids:
                got[ident] = msg
        if len(got) < len(ids):
            await asyncio.sleep(0.05)
    if len(got) < len(ids):
        missing = sorted(set(ids) - set(got))
        raise MissionFailedError(f"no final map from sensors {missing[:10]}")
    return got


async def _maps_now(bus: Bus, keys: Keys) -> list[MapReply]:
    """Every sensor's maps as they are now (those that answer in time), by sensor id."""
    got = []
    for reply in await bus.get(keys.agent_map("*"), timeout=_QUERY_TIMEOUT):
        with contextlib.suppress(Exception):
            got.append(decode(reply.payload, MapReply))
    return sorted(got, key=lambda r: r.source)


async def _host_stats(bus: Bus, keys: Keys, expected: int | None) -> list[HostStats]:
    """Every sensor host's counts (bounded retries until `expected` have answered; None:
    those that answer the first query)."""
    deadline = time.monotonic() + _QUERY_TIMEOUT
    got: dict[str, HostStats] = {}
    while time.monotonic() < deadline:
        for reply in await bus.get(keys.host_stats("*"), timeout=_QUERY_TIMEOUT):
            stats = decode(reply.payload, HostStats)
            got[stats.host] = stats
        if expected is None or len(got) >= expected:
            break
        await asyncio.sleep(0.05)
    return [got[name] for name in sorted(got)]


async def _fetch_one(bus: Bus, selector: str, check: Callable[[bytes], bool]) -> bytes:
    deadline = time.monotonic() + _QUERY_TIMEOUT
    while time.monotonic() < deadline:
        for reply in await bus.get(selector, timeout=_QUERY_TIMEOUT):
            if check(reply.payload):
                return reply.payload
        await asyncio.sleep(0.05)
    raise MissionFailedError(f"no answer on {selector}")


async def _follow(
    bus: Bus,
    keys: Keys,
    total: int,
    supervisor: Supervisor,
    progress: Callable[[int, int], None] | None,
    stop: asyncio.Event,
    faults: Sequence[Fault] = (),
    snapshot_ticks: Sequence[int] = (),
    snapshots: dict[int, list[MapReply]] | None = None,
) -> list[int]:
    """Follow the world's ticks to the end and return the ids alive then; send each fault a
    little before its tick (each part applies it at that tick) and take every sensor's maps as
    soon as the world reaches each snapshot tick. A Stop that someone sends meanwhile ends it
    with MissionStoppedError (the world's exit after it is not a failure)."""
    states = bus.subscribe(keys.world_state, maxlen=1024)
    stops = bus.subscribe(keys.stop, maxlen=16)
    schedule, to_take = FaultSchedule(faults), sorted(snapshot_ticks)
    tick = 0
    while True:
        if (heard := stop_in(stops)) is not None:
            raise MissionStoppedError(heard[0], tick, heard[1].reason)
        try:
            supervisor.check()
        except MissionFailedError:
            if (heard := await stop_within(stops, _STOP_HEARD_WITHIN)) is not None:
                raise MissionStoppedError(heard[0], tick, heard[1].reason) from None
            raise
        if stop.is_set():
            raise KeyboardInterrupt
        try:
            items = await asyncio.wait_for(states.get_batch(), 0.25)
        except TimeoutError:
            continue
        for item in items:
            state = decode(item.payload, WorldState)
            tick = state.tick
            if progress is not None:
                progress(min(state.tick, total), total)
            # each fault goes out SEND_LEAD ticks before it is due (or at once): there in time
            for fault in schedule.to_send(state.tick):
                bus.put(keys.fault, encode(fault))
            while to_take and state.tick >= to_take[0] and snapshots is not None:
                snapshots[to_take.pop(0)] = await _maps_now(bus, keys)
            if state.final:
                return [int(i) for i in state.ids]


async def _recording_whole(
    recorded: Inbox[Received], path: Path | None, supervisor: Supervisor
) -> None:
    """Wait (at most `_RECORD_TIMEOUT` s) for the world to say its recording is whole."""
    deadline = time.monotonic() + _RECORD_TIMEOUT
    while time.monotonic() < deadline:
        supervisor.check()
        try:
            async with asyncio.timeout(0.25):
                items = await recorded.get_batch()
        except TimeoutError:
            continue
        if any(decode(item.payload, Recorded).path == str(path) for item in items):
            return
    raise MissionFailedError(f"the recording {path} was not finished in {_RECORD_TIMEOUT:g} s")


@contextlib.asynccontextmanager
async def _beside(work: Coroutine[Any, Any, Any] | None) -> AsyncIterator[None]:
    """Run `work` (if any) as a task while the block runs; cancel it when the block ends."""
    task = asyncio.create_task(work) if work is not None else None
    try:
        yield
    finally:
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def _router_config(
    scenario: Scenario, listen: Sequence[str], plan: AccessPlan | None, tmp_dir: Path
) -> BusConfig:
    """The embedded router's configuration: on `listen` (or a free loopback port); with a
    `plan`, authenticated, ruled and encrypted (the plan gets the settings a client needs)."""
    settings = ["scouting/delay=0"]
    endpoints = list(listen) or [free_tcp_endpoint()]
    if plan is not None:
        # authenticated, ruled and encrypted: tls/ with a certificate authority of our own
        tls = make_tls(tmp_dir / "tls", ["localhost", "127.0.0.1"])
        endpoints = ["tls/localhost:" + endpoints[0].rsplit(":", 1)[1]]
        settings += router_settings(plan, write_users(plan, tmp_dir / "users.txt"))
        settings += tls.router_settings()
        plan.client_settings = tls.client_settings()
    config = BusConfig(mode="router", listen=endpoints, overrides=settings)
    return config.with_lease(scenario.emulator.lease)


@dataclass
class _Launcher:
    """Starts a worker by name: its command (`commands[name]`: the arguments, the user it logs
    in as under a `plan`) and the options every worker takes (`common`), logging to `logs`."""

    plan: AccessPlan | None
    logs: Path
    common: list[str]
    commands: dict[str, tuple[list[str], str]] = field(default_factory=dict)

    def start(self, name: str) -> subprocess.Popen[bytes]:
        args, user = self.commands[name]
        plan = self.plan
        login = [] if plan is None else ["--user", user]
        for setting in [] if plan is None else plan.client_settings:
            login += ["--cfg", setting]
        secret = None if plan is None else plan.passwords[user]
        return _spawn([*args, *login, *self.common], self.logs, name, secret)

    def last_words(self, name: str) -> str:
        """The last lines the worker `name` wrote (its log: stdout and stderr), for the
        message of its failure."""
        path = self.logs / f"{name}.log"
        try:
            with path.open("rb") as log:
                log.seek(max(0, path.stat().st_size - _TAIL_BYTES))
                return tail(log.read().decode(errors="replace"))
        except OSError:
            return ""


def _launcher(
    scenario: Scenario,
    swarm: str,
    plan: AccessPlan | None,
    reach: str,
    tmp_dir: Path,
    log_dir: Path | None,
) -> _Launcher:
    """The launcher of the workers, which join the router at `reach`; writes the scenario
    file they all read."""
    logs = log_dir or tmp_dir
    logs.mkdir(parents=True, exist_ok=True)
    scenario_file = tmp_dir / "scenario.json"
    scenario_file.write_text(json.dumps(scenario.model_dump(mode="json")))
    common = ["-e", reach, "--scenario", str(scenario_file), "--swarm", swarm]
    return _Launcher(plan, logs, common)


def _start_parts(
    launcher: _Launcher,
    supervisor: Supervisor,
    scenario: Scenario,
    groups: Sequence[Sequence[int]],
    checkpoints: Path,
    record: Path | None = None,
) -> None:
    """Start the world (and in real time the radio apart) and one worker per sensor group;
    the world records the mission into `record` (None: no recording)."""

    def spawn(name: str, args: list[str], user: str) -> None:
        launcher.commands[name] = (args, user)
        supervisor.add(name)

    recording = [] if record is None else ["--record", str(record)]
    if scenario.emulator.timing == "realtime":
        # the radio gets a process of its own: its work would make the clock slip
        spawn("world", ["world", "--role", "world", "--role", "fusion", *recording], BROKER)
        spawn("radio", ["world", "--role", "radio"], BROKER)
    else:
        spawn("world", ["world", *recording], BROKER)
    for k, ids in enumerate(groups):
        spec = f"{ids[0]}-{ids[-1]}"
        saved = ["--checkpoint-dir", str(checkpoints)]  # this mission's own
        spawn(f"sensors-{k}", ["agents", "--ids", spec, *saved], f"sensors-{k}")


async def _open_admin_bus(router: Router, reach: str, plan: AccessPlan | None) -> Bus:
    """The orchestrator's own session on the router (as the admin under a `plan`); the router
    is closed if it cannot be opened."""
    admin: dict[str, Any] = {}
    if plan is not None:
        admin = {
            "user": ADMIN,
            "password": plan.passwords[ADMIN],
            "overrides": plan.client_settings,
        }
    try:
        return await Bus.open(BusConfig(mode="client", connect=[reach], **admin))
    except BaseException:
        router.close()
        raise


async def _shut_down(
    bus: Bus, keys: Keys, workers: dict[str, subprocess.Popen[bytes]], router: Router
) -> dict[str, int]:
    """Tell every part to stop, close the session, reap the workers (their exit codes) and
    close the router."""
    with contextlib.suppress(Exception):
        bus.put(keys.stop, encode(Stop(reason="mission over")))
        await asyncio.sleep(0.05)
    await bus.close()
    codes = _reap(workers, grace=10.0)
    router.close()
    return codes


async def run_emulated(
    scenario: Scenario,
    *,
    procs: int | None = None,
    swarm: str = DEFAULT_SWARM,
    listen: Sequence[str] = (),
    on_router: Callable[[str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    stop: asyncio.Event | None = None,
    log_dir: Path | None = None,
    faults: Sequence[Fault] = (),
    snapshot_ticks: Sequence[int] = (),
    during: Callable[[str, AccessPlan | None], Coroutine[Any, Any, Any]] | None = None,
    secure: bool = False,
    intensity: RestartIntensity | None = None,
    record: Path | None = None,
) -> EmulatorResult:
    """Run the mission over Zenoh in worker processes; raises MissionFailedError on failure,
    MissionStoppedError when a Stop that someone else sent ends it first.

    Its sensors run in `procs` processes (None: `default_procs`). `faults` are injected as the
    mission runs, each shortly before its `at_tick` (None: at the start); `snapshot_ticks` are
    the ticks at which every sensor's maps are taken; `during(endpoint, plan)` runs beside the
    mission (a test's traffic, `run --view`'s viewer) and is cancelled at its end. With `secure`
    the router listens on TLS only (a certificate authority made for the run), requires a user
    and password of every session and enforces `protocol.access`'s rules (the plan, with the
    settings a client needs, is handed to `during`). The router listens on `listen` (a free
    loopback port if empty; the workers connect to the first) and `on_router(endpoint)` is told
    where, before the mission starts. A sensor batch that dies is started again within the
    restart `intensity` (`cli.mission.supervisor`); any other worker that dies fails the
    mission. With `record` (an absolute .mcap path) the world worker records the mission there
    (`cli.mission.recording`), and the parts are stopped only once the recording is whole.
    """
    stop = stop or asyncio.Event()
    keys = Keys(swarm)
    total = mission_ticks(scenario)
    groups = split_ids(scenario.sensors.count, default_procs() if procs is None else procs)
    plan = AccessPlan.create(swarm, groups) if secure else None
    with tempfile.TemporaryDirectory(prefix="coopsense-") as tmp:
        tmp_dir = Path(tmp)
        router = Router(_router_config(scenario, listen, plan, tmp_dir))
        if on_router is not None:
            on_router(router.endpoint)
        reach = local_endpoint(router.endpoint)
        launcher = _launcher(scenario, swarm, plan, reach, tmp_dir, log_dir)
        # a sensor batch that dies is started again: its sensors rejoin from their checkpoints
        supervisor = Supervisor(
            launcher.start,
            lambda name: name.startswith("sensors-"),
            intensity,
            launcher.last_words,
        )
        bus = await _open_admin_bus(router, reach, plan)
        try:
            recorded = bus.subscribe(keys.recorded, maxlen=4) if record is not None else None
            _start_parts(launcher, supervisor, scenario, groups, tmp_dir / "checkpoints", record)
            snapshots: dict[int, list[MapReply]] = {}
            async with _beside(during(reach, plan) if during else None):
                alive = await _follow(
                    bus, keys, total, supervisor, progress, stop, faults, snapshot_ticks, snapshots
                )
            result = await collect(bus, keys, scenario, alive, len(groups))
            if recorded is not None:
                await _recording_whole(recorded, record, supervisor)
        finally:
            codes = await _shut_down(bus, keys, supervisor.workers, router)
        said = supervisor.failures(codes)  # while their logs are there
    if said:
        raise MissionFailedError(f"workers exited badly: {said}")
    result.snapshots = snapshots
    result.restarts = dict(supervisor.restarts)
    return result


@dataclass
class Ending:
    """What a finished mission's parts answer (`gather`): the final maps of the sensors alive
    at the end, by id, the centre's map, the world's history, the radio's and the sensor
    hosts' counts. `EmulatorResult` is made of it (`result_of`), live or from a recording."""

    maps: dict[int, MapReply]
    fusion: MapReply
    history: HistoryReply
    radio: RadioStats
    hosts: list[HostStats]

    def messages(self, keys: Keys) -> list[tuple[str, Message]]:
        """Each reply with the key it answers on."""
        said: list[tuple[str, Message]] = [(keys.agent_map(i), m) for i, m in self.maps.items()]
        said += [(keys.fusion_map, self.fusion), (keys.world_history, self.history)]
        said += [(keys.radio_stats, self.radio)]
        return said + [(keys.host_stats(h.host), h) for h in self.hosts]


async def gather(
    bus: Bus, keys: Keys, scenario: Scenario, alive: Sequence[int], hosts: int | None
) -> Ending:
    """Ask a finished mission's parts for its `Ending`: the final maps of the sensors `alive`
    at the end, the centre's map, the world's history, the radio's and the sensor hosts'
    counts (`hosts` of them; None: those that answer). Raises MissionFailedError when a part
    does not answer in time."""
    total = mission_ticks(scenario)
    replies = await _fetch_maps(bus, keys, alive, total - 1)
    fusion = decode(
        await _fetch_one(bus, keys.fusion_map, lambda b: decode(b, MapReply).tick >= total - 1),
        MapReply,
    )
    history = decode(await _fetch_one(bus, keys.world_history, lambda _: True), HistoryReply)
    radio = decode(await _fetch_one(bus, keys.radio_stats, lambda _: True), RadioStats)
    host_stats = await _host_stats(bus, keys, hosts)
    return Ending(replies, fusion, history, radio, host_stats)


def result_of(scenario: Scenario, ending: Ending) -> EmulatorResult:
    """The mission's result, made of what its parts answered at the end."""
    result = _assemble(
        scenario, ending.maps, ending.fusion, ending.history, ending.radio, len(ending.hosts)
    )
    result.hosts = list(ending.hosts)
    result.faults = list(ending.history.faults)
    return result


async def collect(
    bus: Bus, keys: Keys, scenario: Scenario, alive: Sequence[int], hosts: int | None
) -> EmulatorResult:
    """A finished mission's result, asked of its parts (`gather`, then `result_of`)."""
    return result_of(scenario, await gather(bus, keys, scenario, alive, hosts))


async def final_state(bus: Bus, keys: Keys) -> WorldState:
    """The world's final state (the mission's end), once it comes."""
    states = bus.subscribe(keys.world_state, maxlen=64)
    try:
        while True:
            for item in await states.get_batch():
                state = decode(item.payload, WorldState)
                if state.final:
                    return state
    finally:
        states.close()


async def collect_at_end(bus: Bus, keys: Keys, scenario: Scenario) -> EmulatorResult:
    """Wait for the world's final state (the mission's end), then `collect` the result."""
    state = await final_state(bus, keys)
    return await collect(bus, keys, scenario, state.ids.tolist(), None)


def _assemble(
    scenario: Scenario,
    replies: dict[int, MapReply],
    fusion: MapReply,
    history: HistoryReply,
    radio: RadioStats,
    procs: int,
) -> EmulatorResult:
    """The result; a sensor not alive at the end has NaN maps, no counts and no books, and
    so has a map that a sensor does not hold (its process given another scenario's maps or
    user filters)."""
    n, c = scenario.sensors.count, scenario.grid.n_cells
    maps, confidence = {}, {}
    for v in scenario_maps(scenario.consensus):
        maps[v] = np.full((n, c), np.nan)
        confidence[v] = np.zeros((n, c))
        for i, r in replies.items():
            if v not in r.variants:
                continue
            k = r.variants.index(v)
            maps[v][i] = np.where(r.known[k] > 0, r.estimate[k], np.nan)
            confidence[v][i] = r.confidence[k]
    dims = history.dims
    central = np.where(fusion.known[0] > 0, fusion.estimate[0], np.nan)
    return EmulatorResult(
        scenario=scenario,
        ticks=history.ticks,
        maps=maps,
        confidence=confidence,
        centralized=central,
        centralized_confidence=fusion.confidence[0].copy(),
        trajectory=history.trajectory.reshape(history.ticks + 1, history.n, dims),
        leader=history.leader.copy(),
        late=history.late.copy(),
        alive=history.alive.astype(bool),
        radio=radio,
        wall_seconds=history.wall_seconds,
        procs=procs,
        sensor_counts=[dict(replies[i].counts) if i in replies else {} for i in range(n)],
        sensor_books=[dict(replies[i].books) if i in replies else {} for i in range(n)],
        sensor_links={i: dict(r.links) for i, r in replies.items()},
        alive_at_end=sorted(replies),
        world_bytes=history.published_bytes,
    )
