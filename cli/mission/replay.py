"""A recording read back (`coopsense replay`, `coopsense inspect`), without a swarm.

`read_recording` goes once through an MCAP file that `broker_sim.recorder` wrote: what each
channel holds (its family, encoding, schema and message count), the time span, the scenario,
the world's states and the parts' replies at the end. `result_of_recording` makes of those
the same `EmulatorResult` a live run returns (`orchestrate.result_of`, the code `collect`
uses), so that the report code that follows is the live run's own. Sans-IO: it reads a byte
stream.
"""

from __future__ import annotations

import json
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import IO, Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import make_reader
from pydantic import ValidationError

from coopsense.broker_sim.recorder import METADATA, SNAPSHOT
from coopsense.cli.mission.orchestrate import EmulatorResult, Ending, result_of
from coopsense.protocol.jsonform import from_doc
from coopsense.protocol.keys import KeyError_, Keys
from coopsense.protocol.messages import HistoryReply, HostStats, MapReply, RadioStats, WorldState
from coopsense.protocol.scenario import Scenario


class RecordingError(ValueError):
    """The file is not a whole coopsense recording (the message says what is wrong)."""


@dataclass
class Channel:
    """One channel of a recording: its topic (the Zenoh key), key family, message encoding,
    schema name ("" when schemaless) and how many messages it holds."""

    topic: str
    family: str
    encoding: str
    schema: str
    messages: int = 0


@dataclass
class Contents:
    """What a recording holds: the swarm and its scenario, every channel, the first and last
    message times (ns since the epoch; 0 when empty), the ticks the world stated (the last
    state's tick), the ids alive at the end (None without a final state) and the parts' replies
    at the end, by key (each a JSON document; empty if the mission was stopped before)."""

    swarm: str
    scenario: Scenario
    channels: list[Channel]
    start_ns: int = 0
    end_ns: int = 0
    last_tick: int | None = None
    final_ids: list[int] | None = None
    replies: dict[str, dict[str, Any]] = field(default_factory=dict)
    snapshots: list[dict[str, Any]] = field(default_factory=list)  # maps taken as it went

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels)


def _doc(data: bytes, topic: str) -> dict[str, Any]:
    try:
        doc = json.loads(data)
    except ValueError:
        raise RecordingError(f"a message on {topic} is not JSON") from None
    if not isinstance(doc, dict):
        raise RecordingError(f"a message on {topic} is not a JSON object")
    return doc


def _is_reply(keys: Keys, topic: str) -> bool:
    ends = {keys.fusion_map, keys.world_history, keys.radio_stats}
    if topic in ends:
        return True
    rest = topic.removeprefix(keys.prefix + "/").split("/")
    return len(rest) == 3 and (rest[0], rest[2]) in (("agent", "map"), ("host", "stats"))


def read_recording(stream: IO[bytes]) -> Contents:
    """Read a recording from `stream` (binary, seekable); RecordingError if it is not one."""
    try:
        return _read(stream)
    except InvalidMagic:
        raise RecordingError("not an MCAP file (it does not open with MCAP's magic)") from None
    except (McapError, struct.error, EOFError, KeyError, ValueError) as err:
        if isinstance(err, RecordingError):
            raise
        raise RecordingError(f"not a whole MCAP file ({type(err).__name__}: {err})") from None


def _read(stream: IO[bytes]) -> Contents:
    reader = make_reader(stream)
    reader.get_header()
    swarm = next(
        (m.metadata.get("swarm") for m in reader.iter_metadata() if m.name == METADATA), None
    )
    if swarm is None:
        raise RecordingError("an MCAP file, but not a coopsense recording (no coopsense metadata)")
    keys = Keys(swarm)
    counts: Counter[int] = Counter()
    channels: dict[int, Channel] = {}
    scenario: Scenario | None = None
    contents = Contents(swarm, Scenario(), [])
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        if channel.id not in channels:
            name = schema.name if schema is not None else ""
            family = channel.metadata.get("family", channel.topic)
            channels[channel.id] = Channel(channel.topic, family, channel.message_encoding, name)
        counts[channel.id] += 1
        t = message.log_time
        contents.start_ns = t if not contents.start_ns else min(contents.start_ns, t)
        contents.end_ns = max(contents.end_ns, t)
        topic = channel.topic
        if topic == f"{keys.prefix}/scenario":
            scenario = Scenario.model_validate(_doc(message.data, topic))
        elif topic == keys.world_state:
            state = from_doc(_doc(message.data, topic), WorldState)
            contents.last_tick = max(contents.last_tick or 0, state.tick)
            if state.final:
                contents.final_ids = [int(i) for i in state.ids]
        elif _is_reply(keys, topic):
            contents.replies[topic] = _doc(message.data, topic)
        elif topic.startswith(f"{keys.prefix}/{SNAPSHOT}/"):
            contents.snapshots.append(_doc(message.data, topic))
    if scenario is None:
        raise RecordingError("a coopsense recording without its scenario")
    for cid, listed in channels.items():
        listed.messages = counts[cid]
    contents.scenario = scenario
    contents.channels = [channels[c] for c in sorted(channels)]
    return contents


def one_line(err: Exception) -> str:
    """A validation error in one line: its message's first problem, where it is (a recording
    made by an older coopsense lacks a field added since, e.g. a history's `alive`)."""
    if isinstance(err, ValidationError):
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        return f"{err.title}.{where}: {first['msg']}" if where else f"{err.title}: {first['msg']}"
    return " ".join(str(err).split())


def ending_of(contents: Contents) -> Ending:
    """The parts' replies at the end, as `orchestrate.gather` returned them live;
    RecordingError if the recording has no end (the mission was stopped before it)."""
    keys, docs = Keys(contents.swarm), contents.replies
    needed = (keys.fusion_map, keys.world_history, keys.radio_stats)
    missing = [k.removeprefix(keys.prefix + "/") for k in needed if k not in docs]
    if missing or contents.final_ids is None:
        what = ", ".join(missing) or "the world's final state"
        raise RecordingError(f"the recording has no end (no {what}): was the mission stopped?")
    try:
        maps: dict[int, MapReply] = {}
        hosts: list[HostStats] = []
        for topic, doc in sorted(docs.items()):
            rest = topic.removeprefix(keys.prefix + "/").split("/")
            if rest[0] == "agent":
                maps[keys.sensor_of(topic)] = from_doc(doc, MapReply)
            elif rest[0] == "host":
                hosts.append(from_doc(doc, HostStats))
        return Ending(
            maps={i: maps[i] for i in sorted(maps)},
            fusion=from_doc(docs[keys.fusion_map], MapReply),
            history=from_doc(docs[keys.world_history], HistoryReply),
            radio=from_doc(docs[keys.radio_stats], RadioStats),
            hosts=sorted(hosts, key=lambda h: h.host),
        )
    except (ValidationError, ValueError, KeyError_) as err:
        raise RecordingError(f"a reply at the end does not validate: {one_line(err)}") from None


def result_of_recording(contents: Contents) -> EmulatorResult:
    """The mission's result as the live run made it, from the recording's replies, with the
    shown sensor's maps taken as it went as its snapshots (by the tick each was taken at,
    as the live run keys them). Not recorded, so left at its default: the workers' restarts
    (which only `coopsense run`'s supervisor knows)."""
    result = result_of(contents.scenario, ending_of(contents))
    try:
        taken = [from_doc(doc, MapReply) for doc in contents.snapshots]
    except (ValidationError, ValueError, KeyError_) as err:
        said = f"a map taken as the mission went does not validate: {one_line(err)}"
        raise RecordingError(said) from None
    for reply in taken:
        result.snapshots.setdefault(reply.tick + 1, []).append(reply)
    return result
