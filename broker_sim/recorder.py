"""A swarm's recording, sans-IO: what its parts say, written as MCAP into a byte stream.

Told each sample (its key, payload and time), each of the radio's delivery decisions and, at
the end, what the parts answered (`cli.mission.orchestrate.Ending`), it writes an MCAP file
that a replay reads back (`cli.mission.replay`) and Foxglove opens. Topics are the Zenoh keys
themselves, one channel per key; the channel's metadata names its key family (`radio/tx/*`,
the key with its host or sensor replaced by `*`):

- the hot path (`world/tick/*`, `world/control/*`, `radio/tx/*`): the very bytes sent, in
  their documented binary layout (docs/WIRE.md, format 2), message encoding `coopsense-wire`,
  no schema;
- the control plane (`world/state`, `fusion/readings`, `admin/*`, and the replies at the end:
  `agent/*/map`, `fusion/map`, `world/history`, `radio/stats`, `host/*/stats`): JSON documents
  with a JSON Schema per message kind (`protocol.jsonform`, numpy fields as dtype, shape and
  base64 bytes);
- `radio/decisions` (not a Zenoh key): what the radio delivered to whom in each (tick, round),
  the senders each receiver heard, instead of the delivered bundles (which repeat each frame
  once per host that hears it: about seven times the bytes);
- `scenario`: the mission's scenario, once, first;
- `snapshot/agent/*/map` (not a Zenoh key): the shown sensor's map as it answered at the
  animation's ticks (`cli.mission.animated`), for a replay's animation;
- `foxglove/sensors`, `foxglove/links`, `foxglove/leader` (foxglove.SceneUpdate, at each world
  state), `foxglove/maps/shown` (foxglove.Grid: the shown sensor's answer map at each
  snapshot) and, at the end, the truth, the centralized map and every sensor's maps
  (`foxglove/maps/...`) and the counters `coopsense watch` shows (`foxglove/counters`, JSON):
  the channels of the live view (`coopsense view`), made by the same code
  (`broker_sim.foxglove_view.SwarmScene`).

Nothing said is trusted: a control message that does not decode is counted in `skipped` and
left out, never raised.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from coopsense.agents.fusion import pick_answer
from coopsense.broker_sim import foxglove_view
from coopsense.broker_sim.foxglove_view import Shown, SwarmScene
from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.jsonform import schema_of, to_doc
from coopsense.protocol.keys import KeyError_, Keys
from coopsense.protocol.messages import ALL_MESSAGES, MapReply, Message, WorldState
from coopsense.protocol.scenario import Scenario

WIRE_ENCODING = "coopsense-wire"
METADATA = "coopsense"  # the MCAP metadata record that says what the recording is
FORMAT_VERSION = "1"
DECISION_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "coopsense.RadioDecision",
    "description": "what the radio delivered in one (tick, round): the senders each receiver "
    "heard (receivers sorted, each one's senders sorted)",
    "type": "object",
    "properties": {
        "tick": {"type": "integer", "minimum": 0},
        "round": {"type": "integer", "minimum": 0},
        "receivers": {"type": "array", "items": {"type": "integer"}},
        "senders": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}}},
    },
    "required": ["tick", "round", "receivers", "senders"],
    "additionalProperties": False,
}
_HOST_FAMILIES = {"tick": "world/tick/*", "control": "world/control/*", "tx": "radio/tx/*"}


SNAPSHOT = "snapshot"  # the topics of maps taken as the mission goes, under the swarm's prefix


def snapshot_topic(keys: Keys, sensor: int) -> str:
    """Where a recording keeps `sensor`'s maps taken as the mission goes (not a Zenoh key)."""
    return f"{keys.prefix}/{SNAPSHOT}/agent/{sensor}/map"


class Recorder:
    """Writes one mission's recording into `stream` (binary, writable; closed by the caller
    after `finish`).

    `scenario` and `swarm` say whose it is (the scenario is written first, at `time_ns`);
    `compression` is MCAP's chunk compression (default none: the frames, most of the bytes, are
    float data that lz4 shrinks only 1.3x, for 30 us of CPU a message against 17 without, and
    the recorder shares the world's process; the mcap CLI's `mcap compress` does it afterwards),
    `chunk_size` the bytes a chunk gathers before it is written (default 1 MiB)."""

    def __init__(
        self,
        stream: IO[bytes],
        scenario: Scenario,
        swarm: str,
        time_ns: int,
        *,
        compression: CompressionType = CompressionType.NONE,
        chunk_size: int = 1 << 20,
    ) -> None:
        self.scenario, self.keys = scenario, Keys(swarm)
        self.writer = Writer(stream, chunk_size=chunk_size, compression=compression)
        self.writer.start(profile="", library="coopsense")
        self.writer.add_metadata(METADATA, {"swarm": swarm, "format": FORMAT_VERSION})
        self.messages = 0  # written so far
        self.skipped = 0  # control messages that did not decode, left out
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.scene = SwarmScene(scenario)
        schema = json.dumps(Scenario.model_json_schema()).encode()
        sid = self._schema("coopsense.Scenario", "jsonschema", schema)
        topic = self._topic("scenario")
        self._channel(topic, "json", sid, "scenario")
        self._write_json(topic, scenario.model_dump(mode="json"), time_ns)

    def _topic(self, rest: str) -> str:
        return f"{self.keys.prefix}/{rest}"

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = self.writer.register_schema(name, encoding, data)
        return sid

    def _channel(self, topic: str, encoding: str, schema_id: int, family: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            meta = {"family": family}
            cid = self._channels[topic] = self.writer.register_channel(
                topic, encoding, schema_id, meta
            )
        return cid

    def _add(self, cid: int, data: bytes, time_ns: int) -> None:
        self.writer.add_message(cid, log_time=time_ns, data=data, publish_time=time_ns)
        self.messages += 1

    def _write_json(self, topic: str, doc: Mapping[str, Any], time_ns: int) -> None:
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
        self._add(self._channels[topic], text, time_ns)

    def family(self, key: str) -> str | None:
        """The key family of `key` (its host or sensor as `*`), or None if not the swarm's."""
        prefix = self.keys.prefix + "/"
        if not key.startswith(prefix):
            return None
        rest = key[len(prefix) :]
        try:
            kind, _, _ = self.keys.host_of(key)
        except KeyError_:
            pass
        else:
            return _HOST_FAMILIES.get(kind, f"radio/{kind}/*")
        parts = rest.split("/")
        if parts[0] == SNAPSHOT:
            return f"{SNAPSHOT}/agent/*/map"
        if len(parts) == 3 and parts[0] in ("agent", "host"):
            return f"{parts[0]}/*/{parts[2]}"
        if rest.startswith("admin/fault/ack/"):
            return "admin/fault/ack/*"
        return rest

    def sample(self, key: str, payload: bytes, time_ns: int) -> bool:
        """Record what was said on `key` at `time_ns` (ns since the epoch); False if it is not
        recorded (another swarm's key, or a control message that does not decode)."""
        family = self.family(key)
        if family is None:
            return False
        if family in _HOST_FAMILIES.values():
            cid = self._channels.get(key)
            if cid is None:
                cid = self._channel(key, WIRE_ENCODING, 0, family)
            self._add(cid, payload, time_ns)
            return True
        try:
            msg = decode(payload, ALL_MESSAGES)  # in either form (protocol.codec)
        except Rejected:
            self.skipped += 1
            return False
        self.message(key, msg, time_ns)
        return True

    def message(self, key: str, msg: Message, time_ns: int) -> None:
        """Record a control-plane message said (or answered) on `key` at `time_ns`, and what
        Foxglove draws of it: a world state's sensors, links and leader, a map's grids."""
        family = self.family(key) or key
        cls = type(msg)
        if key not in self._channels:
            sid = self._schema(f"coopsense.{cls.__name__}", "jsonschema", _schema_bytes(cls))
            self._channel(key, "json", sid, family)
        self._write_json(key, to_doc(msg), time_ns)
        shown: list[Shown] = []
        if isinstance(msg, WorldState):
            shown = self.scene.world(msg, time_ns)
        elif isinstance(msg, MapReply):
            shown = self._grids(key, family, msg, time_ns)
        for one in shown:
            self.foxglove(one, time_ns)

    def decision(
        self, tick: int, round_: int, to: Mapping[int, Sequence[int]], time_ns: int
    ) -> None:
        """Record that in (`tick`, `round_`) each receiver in `to` heard the senders listed."""
        topic = self._topic("radio/decisions")
        if topic not in self._channels:
            schema = json.dumps(DECISION_SCHEMA).encode()
            sid = self._schema("coopsense.RadioDecision", "jsonschema", schema)
            self._channel(topic, "json", sid, "radio/decisions")
        receivers = sorted(to)
        doc = {
            "tick": tick,
            "round": round_,
            "receivers": receivers,
            "senders": [sorted(int(s) for s in to[r]) for r in receivers],
        }
        self._write_json(topic, doc, time_ns)

    def foxglove(self, shown: Shown, time_ns: int) -> None:
        """Write a Foxglove message (`broker_sim.foxglove_view`) on its topic."""
        topic = self._topic(shown.topic)
        cid = self._channels.get(topic)
        if cid is None:
            fs = foxglove_view.schema(shown.schema)
            sid = self._schema(fs.name, fs.encoding, fs.data)
            cid = self._channel(topic, fs.encoding, sid, shown.family)
        self._add(cid, shown.data, time_ns)

    def foxglove_json(
        self, rest: str, json_schema: Mapping[str, Any], doc: Mapping[str, Any], time_ns: int
    ) -> None:
        """Write a JSON document of `json_schema` (its title names it) on `rest`."""
        topic = self._topic(rest)
        if topic not in self._channels:
            data = json.dumps(json_schema).encode()
            sid = self._schema(str(json_schema["title"]), "jsonschema", data)
            self._channel(topic, "json", sid, rest)
        self._write_json(topic, doc, time_ns)

    def _grids(self, key: str, family: str, msg: MapReply, time_ns: int) -> list[Shown]:
        """What a map reply shows: the centre's map (and the truth beside it); a sensor's
        maps, each on its topic; a snapshot's answer map on foxglove/maps/shown."""
        if key == self.keys.fusion_map:
            return [self.scene.truth(time_ns), self.scene.centralized(msg, time_ns)]
        if family.startswith(SNAPSHOT + "/"):
            return self.shown(msg, time_ns)
        return self.scene.sensor_maps(msg, time_ns)

    def shown(self, msg: MapReply, time_ns: int) -> list[Shown]:
        """What foxglove/maps/shown shows of a sensor's reply: its answer map."""
        answer = pick_answer(self.scenario.consensus, msg.variants)
        return [] if answer is None else [self.scene.shown(msg, answer, time_ns)]

    def finish(self) -> None:
        """Write the summary and the footer: the recording is whole."""
        self.writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves it unannotated


def _schema_bytes(cls: type[Message]) -> bytes:
    return json.dumps(schema_of(cls)).encode()
