"""`coopsense world --out DIR`: a part beside the world that, at the mission's end, collects the
result from the swarm's parts and writes what `coopsense run` writes."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

from rich.console import Console

from coopsense.cli.mission.orchestrate import collect_at_end
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.cli.reports.run_report import print_report, write_outputs
from coopsense.protocol.bus import Bus
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

log = logging.getLogger("coopsense.world")


class OutputWriter:
    """A part beside the world: at the mission's end it collects the result from the swarm's
    parts, writes what `coopsense run` writes into `out` and prints the summary, then serves
    nothing until stopped. A part that does not answer is logged; the world goes on."""

    def __init__(self, bus: Bus, scenario: Scenario, swarm: str, out: Path, started: float):
        self.bus, self.scenario, self.keys = bus, scenario, Keys(swarm)
        self.out, self.started = out, started
        self.stopped = asyncio.Event()

    async def run(self) -> None:
        ending = asyncio.create_task(collect_at_end(self.bus, self.keys, self.scenario))
        stopping = asyncio.create_task(self.stopped.wait())
        await asyncio.wait([ending, stopping], return_when=asyncio.FIRST_COMPLETED)
        if not ending.done():
            ending.cancel()
            return
        try:
            result = ending.result()
        except MissionFailedError as err:
            log.error("the mission ended, but its result could not be collected: %s", err)
        else:
            report = write_outputs(result, self.out, self.started)
            print_report(report, Console())
        await stopping

    def stop(self) -> None:
        self.stopped.set()
