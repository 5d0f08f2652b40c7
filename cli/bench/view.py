"""Benchmark of the live view: what a viewer with a client subscribed to everything costs a
real-time swarm.

For each swarm size n it runs the same real-time mission (`scaled_scenario` grown to n sensors,
10 ticks/s, as `coopsense bench realtime` does) `rounds` times each way, alternated (without,
with, without, with, ...) so that both see the same load: without a viewer, and with one served
beside the mission as `coopsense run --view` serves it, a WebSocket client of Foxglove's
protocol (in a thread of this process, as a Foxglove app on the same machine would be)
subscribed to every channel, reading every message. Each run reports the swarm's share of
frames late for their round, of phases that overran and of ticks skipped (`realtime` of `run
--json`), the world's achieved rate, the messages the client got, and the machine's load
average as the run started (`os.getloadavg`, 1 minute), so that a difference can be told from
the load.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import threading
from typing import Any

from coopsense.cli.bench.reference import scaled_scenario
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.view import ViewOptions, open_view, serve_beside
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

_FIGURES = ("frames_late", "phases_overrun", "ticks_skipped", "ticks_per_s")


def _scenario(n: int, ticks: int, cells_per_axis: int) -> Scenario:
    base = scaled_scenario(n, cells_per_axis).model_dump()
    realtime = {"timing": "realtime", "tick_rate": 10.0, "start_timeout": 300.0}
    return Scenario.model_validate({**base, "ticks": ticks, "emulator": realtime})


class _Client(threading.Thread):
    """A Foxglove WebSocket client that subscribes to every channel advertised and reads every
    message until the server goes."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.messages = url, 0

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed  # noqa: PLC0415 - the test extra's
        from websockets.sync.client import connect  # noqa: PLC0415
        from websockets.typing import Subprotocol  # noqa: PLC0415

        try:
            with connect(self.url, subprotocols=[Subprotocol("foxglove.sdk.v1")]) as ws:
                for frame in ws:
                    if isinstance(frame, bytes):
                        self.messages += 1
                        continue
                    doc = json.loads(frame)
                    if doc.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        except (ConnectionClosed, OSError):
            return


def _run(sc: Scenario, procs: int, swarm: str, *, viewed: bool) -> dict[str, Any]:
    load = os.getloadavg()[0]
    client: _Client | None = None
    during = None
    served = None
    if viewed:
        keys, options = Keys(swarm), ViewOptions()
        served = open_view("127.0.0.1", 0, swarm, options)
        served.show(keys, sc, every=False)
        client = _Client(served.url)
        client.start()

        async def during(reach: str, _plan: Any) -> None:
            assert served is not None
            await serve_beside(reach, keys, sc, served, options)

    try:
        result = asyncio.run(run_emulated(sc, procs=procs, swarm=swarm, during=during))
    finally:
        if served is not None:
            served.close()
    if client is not None:
        client.join(timeout=5.0)
    held = result.realtime()
    return {
        "sensors": sc.sensors.count,
        "viewer": viewed,
        "load_1min": round(load, 2),
        "frames_late": held["late_frame_fraction"],
        "phases_overrun": held["phase_overrun_fraction"],
        "ticks_skipped": held["skipped_tick_fraction"],
        "ticks_per_s": result.ticks_per_second,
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
        mine = []
        for _ in range(rounds):
            for viewed in (False, True):
                mine.append(_run(sc, procs, f"bench-view-{n}", viewed=viewed))
                print(f"bench view: {mine[-1]}", flush=True)
        runs += mine
        for viewed in (False, True):
            these = [r for r in mine if r["viewer"] == viewed]
            row: dict[str, Any] = {"sensors": n, "viewer": viewed, "runs": len(these)}
            row |= {f"median_{k}": statistics.median(r[k] for r in these) for k in _FIGURES}
            row["load_1min"] = statistics.median(r["load_1min"] for r in these)
            summary.append(row)
    return {"runs": runs, "summary": summary, "ticks": ticks, "sensor_processes": procs}
