"""Benchmark of the live view: what a viewer with a client subscribed to everything costs a
real-time swarm, beside what `coopsense watch` costs it.

For each swarm size n it runs the same real-time mission (`scaled_scenario` grown to n sensors,
10 ticks/s, its sensors in `procs` processes as `coopsense bench realtime` runs them) once to
warm up (not counted: the first run after others loads what they left cold), then `rounds` times
each of three ways, the order turned round by one each round so that no way always runs first:
with nothing beside it; with `coopsense watch --json` (a refresh a second, as by default); and
with a viewer beside the mission as `coopsense run --view` runs it (`coopsense view` in a
process of its own) and a WebSocket client of Foxglove's protocol (in a thread of this process,
as a Foxglove app on the same machine would be) subscribed to every channel, reading every
message. Each run reports the swarm's share of frames late for their round, of phases that
overran and of ticks skipped (`realtime` of `run --json`), the world's achieved rate, the
messages the client got, the CPU per tick between the mission's first and last tick of the
swarm's processes (world, radio, fusion centre, sensors) and of the watcher's or viewer's
(sampled from /proc as `bench realtime` samples it, start-up left out), and the machine's load
average as the run started (`os.getloadavg`, 1 minute). The CPU per tick tells what watching
costs apart from the load, which moves the late-frame fractions far more on a shared machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Literal

from coopsense.cli.bench.procs import ProcSampler, swarm_marker
from coopsense.cli.bench.reference import scaled_scenario
from coopsense.cli.mission.attach import wait_for_scenario
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.processes import command_beside
from coopsense.cli.mission.view import viewer_beside
from coopsense.cli.mission.view_server import free_port, probe_port
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

_FIGURES = (
    "frames_late",
    "phases_overrun",
    "ticks_skipped",
    "ticks_per_s",
    "swarm_cpu_ms_per_tick",
    "beside_cpu_ms_per_tick",
)


def _free_port() -> int:
    """A port a viewer can listen on now (the viewer's own start checks it again)."""
    port = free_port("127.0.0.1")
    probe_port("127.0.0.1", port, "bench")
    return port


def _scenario(n: int, ticks: int, cells_per_axis: int) -> Scenario:
    base = scaled_scenario(n, cells_per_axis).model_dump()
    realtime = {"timing": "realtime", "tick_rate": 10.0, "start_timeout": 300.0}
    return Scenario.model_validate({**base, "ticks": ticks, "emulator": realtime})


class _Client(threading.Thread):
    """A Foxglove WebSocket client that connects once the viewer listens, subscribes to every
    channel advertised and reads every message until the server goes (or `done` is set)."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.messages, self.done = url, 0, threading.Event()

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed  # noqa: PLC0415 - the test extra's
        from websockets.sync.client import connect  # noqa: PLC0415
        from websockets.typing import Subprotocol  # noqa: PLC0415

        while not self.done.wait(0.2):  # until the viewer's process listens
            try:
                ws = connect(self.url, subprotocols=[Subprotocol("foxglove.sdk.v1")])
            except OSError:
                continue
            with contextlib.suppress(ConnectionClosed, OSError), ws:
                for frame in ws:
                    if isinstance(frame, bytes):
                        self.messages += 1
                        continue
                    doc = json.loads(frame)
                    if doc.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            return


Beside = Literal["none", "watch", "view"]
BESIDE: tuple[Beside, ...] = ("none", "watch", "view")


def _run(sc: Scenario, procs: int | None, swarm: str, port: int, beside: Beside) -> dict[str, Any]:
    """One real-time mission with nothing beside it, `coopsense watch` (refreshing every
    second, as by default) or a viewer with a client subscribed to everything."""
    load = os.getloadavg()[0]
    client = _Client(f"ws://127.0.0.1:{port}") if beside == "view" else None
    window: list[float] = []  # wall time of the first tick, then of the last

    def on_tick(tick: int, total: int) -> None:
        if (tick >= 1 and not window) or tick >= total:
            window.append(time.monotonic())

    with tempfile.TemporaryDirectory(prefix="coopsense-bench-view-") as tmp:
        log = Path(tmp) / "beside.log"

        async def during(reach: str, _plan: Any) -> None:
            if beside == "view":
                await viewer_beside(reach, swarm, "127.0.0.1", port, log)
                return
            # watch's first look needs the swarm up: it starts once the world answers
            async with await Bus.open(BusConfig(mode="client", connect=[reach])) as bus:
                await wait_for_scenario(bus, Keys(swarm), asyncio.Event())
            watch = ["watch", "-e", reach, "--swarm", swarm, "--json"]
            await command_beside(watch, log, "watch")

        if client is not None:
            client.start()
        # every process of the swarm names it; the watcher's alone runs `watch`, the viewer's `view`
        everyone = ProcSampler(swarm_marker(swarm))
        watcher = ProcSampler(f"\0{beside}\0-e\0")
        try:
            with everyone, watcher:
                mission = run_emulated(
                    sc,
                    procs=procs,
                    swarm=swarm,
                    progress=on_tick,
                    during=None if beside == "none" else during,
                )
                result = asyncio.run(mission)
        finally:
            if client is not None:
                client.done.set()
                client.join(timeout=5.0)
    ticks = (window[-1] - window[0]) / sc.emulator.tick_seconds if len(window) > 1 else 0.0
    watching = watcher.cpu_between(window[0], window[-1]) if ticks else 0.0
    swarm_cpu = everyone.cpu_between(window[0], window[-1]) - watching if ticks else 0.0
    held = result.realtime()
    return {
        "sensors": sc.sensors.count,
        "beside": beside,
        "load_1min": round(load, 2),
        "frames_late": held["late_frame_fraction"],
        "phases_overrun": held["phase_overrun_fraction"],
        "ticks_skipped": held["skipped_tick_fraction"],
        "ticks_per_s": result.ticks_per_second,
        "sensor_processes": result.procs,
        "swarm_cpu_ms_per_tick": 1000 * swarm_cpu / ticks if ticks else 0.0,
        "beside_cpu_ms_per_tick": 1000 * watching / ticks if ticks else 0.0,
        "messages_to_client": client.messages if client is not None else 0,
    }


def bench_view(
    sizes: tuple[int, ...] = (10, 20),
    ticks: int = 60,
    procs: int | None = None,
    rounds: int = 2,
    cells_per_axis: int = 25,
) -> dict[str, Any]:
    """Each size's runs with nothing, `watch` and a viewer beside the mission, in an order
    that turns round each round (no way always first), and their medians."""
    runs: list[dict[str, Any]] = []
    summary: list[dict[str, Any]] = []
    for n in sizes:
        sc = _scenario(n, ticks, cells_per_axis)
        port = _free_port()
        # a first run, not counted, warms what every run loads (imports, compiled kernels)
        _run(sc, procs, f"bench-view-{n}", port, "none")
        mine = []
        for k in range(rounds):  # each round's order turned round by one: none first once in 3
            for beside in BESIDE[k % 3 :] + BESIDE[: k % 3]:
                mine.append(_run(sc, procs, f"bench-view-{n}", port, beside))
                print(f"bench view: {mine[-1]}", file=sys.stderr, flush=True)
        runs += mine
        for beside in BESIDE:
            these = [r for r in mine if r["beside"] == beside]
            row: dict[str, Any] = {"sensors": n, "beside": beside, "runs": len(these)}
            row |= {f"median_{k}": statistics.median(r[k] for r in these) for k in _FIGURES}
            row["load_1min"] = statistics.median(r["load_1min"] for r in these)
            summary.append(row)
    return {"runs": runs, "summary": summary, "ticks": ticks}
