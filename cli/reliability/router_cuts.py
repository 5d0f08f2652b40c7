"""A link between routers cut and mended: checks (rows of docs/RELIABILITY.md).

The layouts and their parts are `cli.reliability.routers`'s (a router per network namespace,
the world in A, sensor batches in B and C).

- `router_link_cut` (`routers_cut`): in the mesh, the link A-B brought down mid-mission (``ip
  link set DEV down`` at both ends) until the world has taken ROUND_TICKS ticks with B's
  traffic round by C, and up again, is ridden out: the mission ends, no map holds a NaN, the
  streaming books balance, every sensor's maps agree within 1e-9 of the map's scale after the
  quiet ticks, and lockstep still equals the reference.
- `chain_partitioned` (`routers_partition`): in the chain, the link B-C brought down for
  SPLIT_SECONDS is a real partition: C's sensors reach neither the world nor B's. The world is
  every sensor's clock (in real time as in lockstep), so the side cut from it takes no tick: the
  world declares C's sensors gone after the lease and goes on with B's, which agree among
  themselves; C's batch finds the world gone and exits, is started again (as a site's
  supervisor would), and after the heal its sensors rejoin from their checkpoints. Their
  books at the cut (a snapshot from C) count as a crashed incarnation's, and the swarm's
  balance; after the quiet ticks every map agrees within 1e-9 of the map's scale.
"""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.agents.stream_books import lost_mass
from coopsense.broker_sim.metrics import disagreement
from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.netns import (
    CHAIN,
    FOLLOWER,
    GROUPS,
    MESH,
    SCENARIO,
    FloatArray,
    Hosts,
    Link,
    dev,
    known_or_nan,
    last_tick,
    wait_for,
)
from coopsense.cli.reliability.routers import (
    CROSSED,
    LOCAL,
    PARTS,
    START_SECONDS,
    Mission,
    books_error,
    finish,
    ledgers,
    logs_folder,
    on_own_router,
    sensor_peers,
    show_peers,
    start_batch,
    start_mission,
    start_routers,
    swarm_name,
    write_scenario,
)
from coopsense.protocol.keys import ids_of, spec_of
from coopsense.protocol.scenario import Scenario

WORLD_GONE = "went away with the mission under way"  # a batch's last words, the world lost
# 6 sensors, as in SCENARIO, but long enough to cut a link and mend it mid-mission: 800 ticks
# (about 35 a second here), sensing off for the last 400 so that the consensus settles after
# the heal.
PARTITION: dict[str, Any] = {
    **SCENARIO,
    "name": "routers-partition",
    "ticks": 800,
    "consensus": {"maps": "all", "quiet_ticks": 400},
    "emulator": {**cast("dict[str, Any]", SCENARIO["emulator"]), "lease": 2.0},
}
# The chain cut at B-C, a real partition: C's sensors reach neither the world nor B's. Sensing
# only for the first 80 ticks (the mowing takes 70), so that each side's agreement can be seen;
# 900 ticks, enough for the consensus to settle after the heal at lockstep's pace here.
SPLIT_SCENARIO: dict[str, Any] = {
    **SCENARIO,
    "name": "routers-split",
    "ticks": 900,
    "consensus": {"maps": "all", "quiet_ticks": 820},
    "emulator": {
        **cast("dict[str, Any]", SCENARIO["emulator"]),
        "lease": 2.0,
        "checkpoint_every": 10,
    },
}
SPLIT: Link = ("b", "c")
SPLIT_AT_TICK = 120
SPLIT_SECONDS = 8.0  # 4 router leases: well past C's batch's finding the world gone (4 s)
SETTLE_TICKS = 300  # the ticks at least left after the heal for the consensus to settle
AGREE = 1e-9  # of the map's scale: the sensors' maps agree within this, as one map
CUT: Link = ("a", "b")  # the world's link to B: B's traffic goes round by C while it is down
CUT_AT_TICK = 20
DOWN_SECONDS = 4.0  # twice the routers' lease: they notice, and route round
ROUND_TICKS = 10  # the link stays down until the world has taken these many ticks through C
_ROUND_SECONDS = 30.0  # at most, in all: mended then, and the check tells it did not go round
_TICK_SECONDS = 60.0  # for the mission to reach CUT_AT_TICK (SPLIT_AT_TICK)
_CUT_SECONDS = 240.0  # for the parts of the long one


def routers_cut() -> Check:
    """The mesh's link A-B cut and mended mid-mission."""
    return router_link_cut()


def routers_partition() -> Check:
    """The chain's link B-C cut and mended mid-mission: C's sensors cut off from the world."""
    return chain_partitioned()


def router_link_cut() -> Check:
    """The mission PARTITION over the mesh, the link CUT down at CUT_AT_TICK for DOWN_SECONDS."""
    x, y = (h.upper() for h in CUT)
    check = Check(
        "a link between routers cut and mended",
        f"a router per host (3 network namespaces) joined as a full mesh; link {x}-{y} brought "
        f"down at both ends (ip link set DEV down) at tick {CUT_AT_TICK} of "
        f"{PARTITION['ticks']} and up again once the world has taken {ROUND_TICKS} ticks, "
        f"{DOWN_SECONDS:g} s at the least (the routers' lease: 2 s), before the quiet ticks; "
        "B's traffic must go round by C (lockstep)",
        "the mission ends and every part exits 0, the routers alive; no NaN in the stream maps, "
        "none in the others but where the reference has one; the books balance to 1e-9; after "
        "the quiet ticks the stream maps agree within 1e-9 of the map's scale; maps equal the "
        "reference's bit for bit",
    )
    sc, cut, peers, (result, codes, alive) = _cut_mission()
    ticks = mission_ticks(sc)
    quiet_from = ticks - sc.consensus.quiet_ticks
    mission = Mission(result, sc)
    stream = mission.maps.get(STREAM)
    spread = disagreement(stream, mission.seen) if stream is not None else float("nan")
    scale = float(np.nanmax(np.abs(mission.central))) if mission.seen.any() else float("nan")
    check.measured = {
        "cut / mended at tick": f"{cut.at_cut} / {cut.at_heal} (quiet from {quiet_from})",
        f"{x}-{y} seen down, then up": f"{cut.seen_down}, {cut.seen_up}",
        "seconds down": f"{cut.seconds:.1f}",
        "B-C bytes before the cut (as many seconds) / during it": (
            f"{cut.before:.0f} / {cut.during}"
        ),
        "ticks": f"{result['last_tick']} of {ticks}",
        "exit codes (follower, world, agents B, C)": [codes[p] for p in PARTS],
        "routers alive at the end": alive,
        "sensors' connections": show_peers(peers),
        "cells the fusion centre has not seen": int((~mission.seen).sum()),
        "stream map cells unknown": mission.unknown(STREAM),
        "cells unknown where the reference knows them (or known where it does not)": (
            mission.nan_mismatch()
        ),
        **mission.figures(),
        "stream disagreement / scale": f"{spread / scale:.1e}",
    }
    check.happened = (
        cut.seen_down
        and cut.seen_up
        and cut.world_running
        and cut.at_cut >= CUT_AT_TICK
        and cut.at_cut + ROUND_TICKS <= cut.at_heal < quiet_from
        and cut.during > 10 * cut.before + CROSSED
        and on_own_router(peers)
    )
    check.held = (
        mission.ran(codes, alive, ticks)
        and bool(mission.seen.all())
        and mission.nan_mismatch() == 0
        and mission.unknown(STREAM) == 0
        and mission.books < 1e-9
        and spread <= 1e-9 * scale
        and mission.equal
    )
    return check


def _cut_mission() -> tuple[
    Scenario, Cut, dict[str, set[str]], tuple[dict[str, Any], dict[str, int | None], bool]
]:
    """Run PARTITION over the mesh with the link CUT cut and mended: the scenario, the cut,
    the sensors' connections and what `finish` gives."""
    with tempfile.TemporaryDirectory(prefix="coopsense-routers-cut-") as tmp:
        folder = Path(tmp)
        scenario_file, sc = write_scenario(folder, PARTITION)
        progress = folder / "tick"
        with Hosts.create(logs_folder(folder), MESH) as hosts:
            start_routers(hosts)
            out = start_mission(hosts, folder, scenario_file, swarm_name("cut"), progress)
            peers = sensor_peers(hosts)
            what = f"the follower to see tick {CUT_AT_TICK}"
            wait_for(lambda: last_tick(progress) >= CUT_AT_TICK, _TICK_SECONDS, what, hosts)
            cut = cut_and_mend(hosts, progress)
            return sc, cut, peers, finish(hosts, out, _CUT_SECONDS)


def chain_partitioned() -> Check:
    """SPLIT_SCENARIO over the chain, the link SPLIT down at SPLIT_AT_TICK for SPLIT_SECONDS."""
    x, y = (h.upper() for h in SPLIT)
    near, far = ids_of(GROUPS["b"]), ids_of(GROUPS["c"])
    sensing = SPLIT_SCENARIO["ticks"] - SPLIT_SCENARIO["consensus"]["quiet_ticks"]
    agree = _show_scale(AGREE)
    check = Check(
        "a partition between routers, then heal",
        f"a router per host (3 network namespaces) joined as a chain A-B-C; link {x}-{y} "
        f"brought down at both ends (ip link set DEV down) at tick {SPLIT_AT_TICK} of "
        f"{SPLIT_SCENARIO['ticks']} and up again {SPLIT_SECONDS:g} s later: sensors "
        f"{spec_of(far)} in C reach neither the world nor sensors {spec_of(near)} in B; sensing "
        f"off from tick {sensing} so that agreement can be seen; C's batch started again when "
        "it exits, as a site's supervisor would (lockstep: the world is every sensor's clock, so "
        "the side cut from it does not run, in real time as in lockstep)",
        f"C's sensors declared gone after the lease and back after the heal; from C during the "
        f"cut only sensors {spec_of(far)} answer, and they take no tick (their books then are "
        "counted as a crashed incarnation's, what they held as lost); from A a second before "
        f"the heal only sensors {spec_of(near)}, with no NaN, and they agree within {agree} "
        "of the map's scale; C's batch, the world gone, exits and its sensors rejoin from "
        "their checkpoints; the mission ends and every part exits 0 (C's again), the routers "
        "alive; no NaN in the stream maps; the books balance to 1e-9; after the quiet ticks "
        f"all the stream maps agree within {agree} of the map's scale",
    )
    sc, split, peers, (result, codes, alive), logs = _split_mission()
    ticks = mission_ticks(sc)
    mission = Mission(result, sc)
    books = books_error(result, split.far)
    scale = float(np.nanmax(np.abs(mission.central))) if mission.seen.any() else float("nan")
    reached, cut_off = (sorted(int(i) for i in shot) for shot in (split.near, split.far))
    stalled = sorted({m["tick"] for m in split.far.values()})
    near_ticks = sorted({m["tick"] for m in split.near.values()})
    near_maps = _stream_rows(split.near, near)
    near_spread = disagreement(near_maps, mission.seen) / scale
    stream = mission.maps.get(STREAM)
    spread = disagreement(stream, mission.seen) / scale if stream is not None else float("nan")
    gone, back = (_sensors_said(logs["world"], what) for what in ("is gone", "is back"))
    rejoined = logs.get("agents-c-again", "").count("checkpoint of tick")
    check.measured = {
        "cut / mended at tick": f"{split.at_cut} / {split.at_heal} (of {ticks})",
        f"{x}-{y} seen down, then up": f"{split.seen_down}, {split.seen_up}",
        "sensors declared gone / back (the world's log)": f"{spec_of(gone)} / {spec_of(back)}",
        "C's batch exited (code, s after the cut)": (
            f"{split.far_exit}, {split.far_after:.1f}"
            + (" (the world gone)" if WORLD_GONE in logs["agents-c"] else "")
        ),
        "C's sensors rejoined from a checkpoint": rejoined,
        "sensors reached from C during the cut (at tick)": (
            f"{spec_of(cut_off) or 'none'} ({', '.join(map(str, stalled))})"
        ),
        "what they held then, lost": f"{lost_share(result, split.far):.1%}",
        "sensors reached from A before the heal (at tick)": (
            f"{spec_of(reached) or 'none'} ({', '.join(map(str, near_ticks))})"
        ),
        "their stream disagreement / scale": f"{near_spread:.1e}",
        "ticks": f"{result['last_tick']} of {ticks}",
        "exit codes (follower, world, agents B, C again)": list(codes.values()),
        "routers alive at the end": alive,
        "sensors' connections": show_peers(peers),
        "sensors that answered": f"{mission.answered} of {sc.sensors.count}",
        "stream map cells unknown": mission.unknown(STREAM),
        "books error": f"{books:.1e}",
        "stream disagreement / scale at the end": f"{spread:.1e}",
        "worst stream RMSE / fusion centre's (shown, not judged)": "{:.4f} / {:.4f}".format(
            *mission.rmse()
        ),
    }
    check.happened = (
        split.seen_down
        and split.seen_up
        and split.far_exit is not None
        and gone == far
        and cut_off == far
        and reached == near
        and SPLIT_AT_TICK <= split.at_cut <= split.at_heal <= ticks - SETTLE_TICKS
        and on_own_router(peers)
    )
    check.held = (
        back == far
        and rejoined == len(far)
        and len(stalled) == 1
        and stalled[0] <= split.at_cut + 1
        and near_spread <= AGREE
        and not np.isnan(near_maps).any()
        and mission.ran(codes, alive, ticks)
        and mission.unknown(STREAM) == 0
        and books < 1e-9
        and spread <= AGREE
    )
    return check


def _split_mission() -> tuple[
    Scenario,
    Split,
    dict[str, set[str]],
    tuple[dict[str, Any], dict[str, int | None], bool],
    dict[str, str],
]:
    """Run SPLIT_SCENARIO over the chain with the link SPLIT cut and mended: the scenario, the
    split, the sensors' connections, what `finish` gives and the parts' logs."""
    with tempfile.TemporaryDirectory(prefix="coopsense-routers-split-") as tmp:
        folder = Path(tmp)
        scenario_file, sc = write_scenario(folder, SPLIT_SCENARIO)
        progress, swarm = folder / "tick", swarm_name("split")
        with Hosts.create(logs_folder(folder), CHAIN) as hosts:
            start_routers(hosts)
            out = start_mission(hosts, folder, scenario_file, swarm, progress)
            peers = sensor_peers(hosts)
            shots = [Snapshot.start(hosts, host, folder, swarm) for host in ("c", "a")]
            what = f"the follower to see tick {SPLIT_AT_TICK}"
            wait_for(lambda: last_tick(progress) >= SPLIT_AT_TICK, _TICK_SECONDS, what, hosts)
            split = split_and_heal(hosts, folder, scenario_file, swarm, progress, shots)
            far = "agents-c-again" if "agents-c-again" in hosts.procs else "agents-c"
            done = finish(hosts, out, _CUT_SECONDS, ("follower", "world", "agents-b", far))
            logs = {name: hosts.log(name, lines=100_000) for name in hosts.procs}
            return sc, split, peers, done, logs


@dataclass
class Cut:
    """What the cut and mend of CUT did, as seen from the hosts and the follower."""

    at_cut: int
    at_heal: int
    seen_down: bool
    seen_up: bool
    world_running: bool  # at the heal
    seconds: float  # how long CUT was down
    before: float  # bytes B and C exchanged directly in as many seconds before the cut
    during: int  # bytes they exchanged during the cut


def cut_and_mend(hosts: Hosts, progress: Path) -> Cut:
    """Bring CUT down at both ends for DOWN_SECONDS, and on until the world has taken
    ROUND_TICKS ticks (B's traffic round by C; _ROUND_SECONDS at most), and up again; what
    B-C carried meanwhile. How long the routers take to route round varies (their lease, then
    lockstep's resend of what the dead link swallowed), so a fixed time may see none of it."""
    start = sum(hosts.link_bytes("b", dev("b", "c")))
    time.sleep(1.0)  # what B and C exchange directly with every link up: their routers' upkeep
    direct = sum(hosts.link_bytes("b", dev("b", "c")))
    upkeep = direct - start  # a second's
    hosts.set_link(*CUT, up=False)
    down_at = time.monotonic()
    at_cut = last_tick(progress)
    seen_down = not hosts.link_up(*CUT)
    time.sleep(DOWN_SECONDS)  # the routers cannot have routed round before their lease
    while last_tick(progress) < at_cut + ROUND_TICKS:
        if time.monotonic() - down_at > _ROUND_SECONDS:
            break  # mended anyway: the check tells the ticks did not go round
        time.sleep(0.05)
    during = sum(hosts.link_bytes("b", dev("b", "c"))) - direct
    hosts.set_link(*CUT, up=True)
    seconds = time.monotonic() - down_at
    at_heal = last_tick(progress)
    seen_up = hosts.link_up(*CUT)
    running = hosts.procs["world"].poll() is None
    return Cut(at_cut, at_heal, seen_down, seen_up, running, seconds, upkeep * seconds, during)


@dataclass
class Split:
    """What the cut and mend of SPLIT did, as seen from the hosts and the follower."""

    at_cut: int
    at_heal: int
    seen_down: bool
    seen_up: bool
    far_exit: int | None  # C's batch's exit code during the cut (None: it ran on)
    far_after: float  # seconds from the cut to its exit
    far: dict[str, Any]  # sensor -> map: what host C reached at the cut
    near: dict[str, Any]  # sensor -> map: what host A reached at the end of the cut


def split_and_heal(
    hosts: Hosts,
    folder: Path,
    scenario: Path,
    swarm: str,
    progress: Path,
    shots: Sequence[Snapshot],
) -> Split:
    """Bring SPLIT down for SPLIT_SECONDS and up again. Meanwhile take the maps C reaches at
    once (`shots`: C's snapshot, then A's), start C's batch again once it exits (as a site's
    supervisor would), and take the maps A reaches a second before the heal."""
    far_shot, near_shot = shots
    hosts.set_link(*SPLIT, up=False)
    cut, at_cut = time.monotonic(), last_tick(progress)
    seen_down = not hosts.link_up(*SPLIT)
    far = far_shot.take()  # no tick comes to C from now on: its sensors hold what they had
    batch = hosts.procs["agents-c"]
    with contextlib.suppress(subprocess.TimeoutExpired):
        batch.wait(timeout=max(0.0, cut + SPLIT_SECONDS - 3.0 - time.monotonic()))
    far_exit, far_after = batch.poll(), time.monotonic() - cut
    if far_exit is not None:
        start_batch(hosts, "c", "agents-c-again", folder, scenario, swarm)
    time.sleep(max(0.0, cut + SPLIT_SECONDS - 1.0 - time.monotonic()))
    near = near_shot.take()
    time.sleep(max(0.0, cut + SPLIT_SECONDS - time.monotonic()))  # the rest of the cut
    hosts.set_link(*SPLIT, up=True)
    at_heal, seen_up = last_tick(progress), hosts.link_up(*SPLIT)
    return Split(at_cut, at_heal, seen_down, seen_up, far_exit, far_after, far, near)


@dataclass
class Snapshot:
    """A snapshot (`netns.snapshot`) started in a host ahead of time: connected, it takes
    the maps of the sensors that host reaches when told to (`take`)."""

    hosts: Hosts
    name: str
    folder: Path

    @classmethod
    def start(cls, hosts: Hosts, host: str, folder: Path, swarm: str) -> Snapshot:
        """Start it in `host` and wait until it is connected to the host's router."""
        shot = cls(hosts, f"snapshot-{host}", folder)
        ready, go, out = (str(shot.path(end)) for end in ("ready", "go", "json"))
        args = ["snapshot", "-e", LOCAL, "--swarm", swarm, "--out", out, "--ready", ready]
        proc = hosts.python(host, shot.name, "-m", FOLLOWER, *args, "--go", go)
        up = f"{shot.name} to connect"
        wait_for(lambda: Path(ready).exists() or proc.poll() is not None, START_SECONDS, up, hosts)
        if proc.poll() is not None:
            raise RuntimeError(f"{shot.name} exited {proc.poll()}\n{hosts.logs()}")
        return shot

    def path(self, end: str) -> Path:
        return self.folder / f"{self.name}.{end}"

    def take(self) -> dict[str, Any]:
        """Tell it to take the maps; sensor -> map (as the follower writes them)."""
        proc = self.hosts.procs[self.name]
        self.path("go").write_text("go\n")
        done = f"{self.name} to take the maps"
        wait_for(lambda: proc.poll() is not None, START_SECONDS, done, self.hosts)
        out = self.path("json")
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"{self.name} exited {proc.returncode}\n{self.hosts.logs()}")
        maps: dict[str, Any] = json.loads(out.read_text())["sensors"]
        return maps


def lost_share(result: dict[str, Any], gone: dict[str, Any]) -> float:
    """What the incarnations that went (`gone`, as in `books_error`) held at their going, as
    a share of what the swarm injected (`agents.streaming.lost_mass`)."""
    books, _ = ledgers(result["sensors"])
    crashed = [(int(i), m["books"], m["links"]) for i, m in gone.items() if m["books"]]
    return float(lost_mass(books, crashed))


def _stream_rows(maps: dict[str, Any], ids: Sequence[int]) -> FloatArray:
    """(len(ids), cells) stream maps of the sensors `ids` among `maps` (sensor -> map, as the
    follower writes them), NaN where unknown (a whole row for one missing)."""
    rows = []
    for i in ids:
        got = maps.get(str(i))
        row = known_or_nan(got, got["variants"].index(STREAM)) if got is not None else None
        rows.append(row)
    cells = next((len(r) for r in rows if r is not None), 1)
    return np.array([r if r is not None else np.full(cells, np.nan) for r in rows])


def _sensors_said(log: str, what: str) -> list[int]:
    """The sensors a log says ``sensor N <what>`` of (the world's "is gone", "is back")."""
    return sorted({int(n) for n in re.findall(rf"sensor (\d+) {what}", log)})


def _show_scale(share: float) -> str:
    """A power of ten as the rows write it: 1e-9, not 1e-09."""
    mantissa, exponent = f"{share:e}".split("e")
    return f"{float(mantissa):g}e{int(exponent)}"
