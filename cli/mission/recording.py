"""`coopsense world --record FILE.mcap` (and `coopsense run --record`): the recorder's shell.

A part beside the world that taps the world process's bus: it subscribes to what the swarm
sends (the hosts' ticks, controls and frames, the world's states and readings, faults, their
acknowledgements, stop), hears the radio's delivery decisions from the radio actor of its
own process, asks the shown sensor for its map at the animation's ticks
(`cli.mission.animated`) as `coopsense run` does, and at the mission's end asks the parts what a
replay needs (`orchestrate.gather`) and records their replies too, with the counters `watch`
would show of them; then it closes the file and
says so on `record/done` (`messages.Recorded`), so that whoever stops the swarm can wait for a
whole recording. What it writes, and how, is `broker_sim.recorder` (sans-IO).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from coopsense.broker_sim.foxglove_view import COUNTERS
from coopsense.broker_sim.radio import RadioActor
from coopsense.broker_sim.recorder import Recorder, snapshot_topic
from coopsense.cli.mission.animated import SHOWN_SENSOR, animation_ticks
from coopsense.cli.mission.orchestrate import Ending, final_state, gather
from coopsense.cli.mission.processes import world_at
from coopsense.cli.mission.snapshot import (
    Replies,
    ShownMap,
    build_snapshot,
    expected_tokens,
    pick_variant,
    snapshot_schema,
)
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.protocol.bus import Bus, BusError, InboxClosed
from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.lifecycle import Part
from coopsense.protocol.messages import MapReply, Recorded
from coopsense.protocol.scenario import Scenario

log = logging.getLogger("coopsense.world")
SUFFIX = ".mcap"
SNAPSHOT_TIMEOUT = 5.0  # s a snapshot waits for the shown sensor's answer


def recording_path(path: Path) -> str | None:
    """Why `path` cannot take a recording (None if it can): it must end in .mcap and not be a
    folder; its folder is made if missing."""
    if path.suffix != SUFFIX:
        return f"a recording is an {SUFFIX} file"
    if path.is_dir():
        return "is a folder"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):
            pass
    except OSError as err:
        return err.strerror or str(err)
    return None


class RecordingPart:
    """Records the swarm's mission into `path` (overwritten): see the module docstring.

    `radio` is the radio actor of this process, whose delivery decisions are recorded (None:
    the radio runs elsewhere, and the recording has no `radio/decisions`)."""

    def __init__(
        self, bus: Bus, scenario: Scenario, swarm: str, path: Path, radio: RadioActor | None
    ) -> None:
        self.bus, self.scenario, self.keys, self.path = bus, scenario, Keys(swarm), path
        self.file = path.open("wb")
        self.recorder: Recorder | None = Recorder(self.file, scenario, swarm, time.time_ns())
        keys = self.keys
        self.inbox = bus.subscribe(keys.tick("*"))
        for key in (keys.control("*"), keys.fusion_readings, keys.fault_acks, keys.stop):
            bus.subscribe(key, into=self.inbox)
        # what the radio takes in (frames, states, faults) it hands over when it is here
        self.from_radio: list[tuple[str, bytes]] = []
        if radio is not None:
            radio.decided = self._decided
            radio.heard = self._heard
        else:
            for key in (keys.tx("*"), keys.world_state, keys.fault):
                bus.subscribe(key, into=self.inbox)
        self.states = bus.subscribe(keys.world_state)  # for the snapshots' ticks
        self.stopped = asyncio.Event()

    def _decided(
        self, tick: int, round_: int, to: Mapping[int, Sequence[tuple[int, bytes]]]
    ) -> None:
        if self.recorder is not None:
            heard = {r: [s for s, _ in frames] for r, frames in to.items()}
            self.recorder.decision(tick, round_, heard, time.time_ns())

    def _heard(self, key: str, payload: bytes) -> None:
        self.from_radio.append((key, payload))  # written with the next batch, off its path

    def _drain(self, items: Sequence[tuple[str, bytes]]) -> None:
        taken, self.from_radio = self.from_radio, []
        if self.recorder is not None:
            now = time.time_ns()
            for key, payload in (*taken, *items):
                self.recorder.sample(key, payload, now)

    async def run(self) -> None:
        tasks = [asyncio.create_task(self._record_the_end())]
        tasks.append(asyncio.create_task(self._record_snapshots()))
        try:
            while True:
                try:
                    self._drain(await self.inbox.get_batch())
                except InboxClosed:
                    break
            await self.stopped.wait()
        finally:
            for task in tasks:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def _record_snapshots(self) -> None:
        """The shown sensor's map at each of the animation's ticks, once the world is there
        (a sensor that does not answer in time, or answers nonsense, leaves that one out)."""
        topic = snapshot_topic(self.keys, SHOWN_SENSOR)
        try:
            for tick in animation_ticks(self.scenario):
                await world_at(self.states, tick)
                replies = await self.bus.get(
                    self.keys.agent_map(SHOWN_SENSOR), timeout=SNAPSHOT_TIMEOUT
                )
                for reply in replies:
                    with contextlib.suppress(Rejected):
                        msg = decode(reply.payload, MapReply)
                        if self.recorder is not None:
                            self.recorder.message(topic, msg, time.time_ns())
        except (InboxClosed, BusError, Rejected):
            return  # the mission (or the bus) ended first, or a state that is not one

    async def _record_the_end(self) -> None:
        """At the mission's end: what the parts answer, recorded; the file closed; said."""
        state = await final_state(self.bus, self.keys)
        try:
            ending = await gather(self.bus, self.keys, self.scenario, state.ids.tolist(), None)
        except (MissionFailedError, BusError) as err:  # a part silent, or the bus closing
            log.error("the mission ended, but the recording has no end: %s", err)
            return
        self._drain(self.inbox.get_nowait_all())  # what came before the replies goes first
        if self.recorder is None:
            return
        now = time.time_ns()
        for key, msg in ending.messages(self.keys):
            self.recorder.message(key, msg, now)
        self._record_counters(ending, now)
        messages = self.recorder.messages
        self._close()
        size = self.path.stat().st_size
        self.bus.put(
            self.keys.recorded, encode(Recorded(path=str(self.path), messages=messages, size=size))
        )
        log.info("recorded %d messages, %d bytes, in %s", messages, size, self.path)

    def _record_counters(self, ending: Ending, time_ns: int) -> None:
        """The end as the live view shows it: the shown sensor's final map, and what `watch`
        would show (foxglove/counters)."""
        if self.recorder is None:
            return
        replies = Replies(maps=dict(ending.maps), fusion=ending.fusion, radio=ending.radio)
        present = expected_tokens(0) | {f"sensor/{i}" for i in ending.maps}
        snap = build_snapshot(self.scenario, self.keys.swarm, replies, present)
        shown = None
        reply = ending.maps.get(SHOWN_SENSOR)
        if reply is not None:
            for one in self.recorder.shown(reply, time_ns):
                self.recorder.foxglove(one, time_ns)
            answer = pick_variant(self.scenario, reply.variants)
            shown = ShownMap(SHOWN_SENSOR, answer, reply.tick) if answer is not None else None
        doc = snap.to_json(shown)
        self.recorder.foxglove_json(COUNTERS, snapshot_schema(), doc, time_ns)

    def _close(self) -> None:
        recorder, self.recorder = self.recorder, None
        if recorder is not None:
            recorder.finish()
            self.file.close()

    def stop(self) -> None:
        """End the recording (a mission stopped before its end leaves one without the parts'
        replies: a replay says so)."""
        self.inbox.close()
        self._close()
        self.stopped.set()


def recorder_beside(
    scenario: Scenario, swarm: str, path: Path
) -> Callable[[Bus, Sequence[Part]], Part]:
    """The maker of the recording part that `broker.run_broker` runs beside its parts."""

    def make(bus: Bus, parts: Sequence[Part]) -> Part:
        radio = next((p for p in parts if isinstance(p, RadioActor)), None)
        return RecordingPart(bus, scenario, swarm, path, radio)

    return make
