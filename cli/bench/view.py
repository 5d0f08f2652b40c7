"""Benchmark of the live view: what a viewer with a client subscribed to everything costs a
real-time swarm.

For each swarm size n it runs the same real-time mission (`scaled_scenario` grown to n sensors,
10 ticks/s, as `coopsense bench realtime` does) `rounds` times each way, alternated (without,
with, without, with, ...) so that both see the same load: without a viewer, and with one beside
the mission as `coopsense run --view` runs it (`coopsense view` in a process of its own) and a
WebSocket client of Foxglove's protocol (in a thread of this process, as a Foxglove app on the
same machine would be) subscribed to every channel, reading every message. Each run reports
the swarm's share of frames late for their round, of phases that overran and of ticks skipped
(`realtime` of `run --json`), the world's achieved rate, the messages the client got, the CPU
all the run's processes used per tick (this one's, with the router and the client, and its
children's: world, radio, sensors and the viewer; `resource.getrusage`), and the machine's load
average as the run started (`os.getloadavg`, 1 minute): the CPU per tick tells what viewing
costs apart from the load, which moves the late-frame fractions far more on a shared machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import resource
import socket
import statistics
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from coopsense.cli.bench.reference import scaled_scenario
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.view import probe_port, viewer_beside
from coopsense.protocol.scenario import Scenario

_FIGURES = ("frames_late", "phases_overrun", "ticks_skipped", "ticks_per_s", "cpu_ms_per_tick")


def _free_port() -> int:
    """A port a viewer can listen on now (the viewer's own start checks it again)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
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


def _cpu() -> tuple[float, float]:
    """CPU seconds used so far by this process and by its reaped children."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _run(sc: Scenario, procs: int, swarm: str, port: int, *, viewed: bool) -> dict[str, Any]:
    load = os.getloadavg()[0]
    client = _Client(f"ws://127.0.0.1:{port}") if viewed else None
    before = _cpu()
    with tempfile.TemporaryDirectory(prefix="coopsense-bench-view-") as tmp:
        log = Path(tmp) / "view.log"

        async def during(reach: str, _plan: Any) -> None:
            await viewer_beside(reach, swarm, "127.0.0.1", port, log)

        if client is not None:
            client.start()
        try:
            mission = run_emulated(sc, procs=procs, swarm=swarm, during=during if viewed else None)
            result = asyncio.run(mission)
        finally:
            if client is not None:
                client.done.set()
                client.join(timeout=5.0)
    after = _cpu()
    held = result.realtime()
    ticks = sc.ticks or 1
    return {
        "sensors": sc.sensors.count,
        "viewer": viewed,
        "load_1min": round(load, 2),
        "frames_late": held["late_frame_fraction"],
        "phases_overrun": held["phase_overrun_fraction"],
        "ticks_skipped": held["skipped_tick_fraction"],
        "ticks_per_s": result.ticks_per_second,
        "cpu_ms_per_tick": 1000 * (sum(after) - sum(before)) / ticks,
        "messages_to_client": client.messages if client is not None else 0,
    }


def bench_view(
    sizes: tuple[int, ...] = (10, 20),
    ticks: int = 60,
    procs: int = 2,
    rounds: int = 2,
    cells_per_axis: int = 25,
) -> dict[str, Any]:
    """Each size's runs without and with a viewer, alternated, and their medians."""
    runs: list[dict[str, Any]] = []
    summary: list[dict[str, Any]] = []
    for n in sizes:
        sc = _scenario(n, ticks, cells_per_axis)
        port = _free_port()
        mine = []
        for _ in range(rounds):
            for viewed in (False, True):
                mine.append(_run(sc, procs, f"bench-view-{n}", port, viewed=viewed))
                print(f"bench view: {mine[-1]}", file=sys.stderr, flush=True)
        runs += mine
        for viewed in (False, True):
            these = [r for r in mine if r["viewer"] == viewed]
            row: dict[str, Any] = {"sensors": n, "viewer": viewed, "runs": len(these)}
            row |= {f"median_{k}": statistics.median(r[k] for r in these) for k in _FIGURES}
            row["load_1min"] = statistics.median(r["load_1min"] for r in these)
            summary.append(row)
    return {"runs": runs, "summary": summary, "ticks": ticks, "sensor_processes": procs}
