"""Foxglove's messages read as a client of ours would read them: decoded with Google's
protobuf runtime under the FileDescriptorSet a channel carries, never with the SDK that wrote
them, and a WebSocket frame of Foxglove's protocol taken apart as its spec says."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message


def message_class(schema_name: str, descriptor_set: bytes) -> type[Message]:
    """The protobuf class of `schema_name` (e.g. foxglove.SceneUpdate) built from a serialised
    FileDescriptorSet, each file added after the files it imports."""
    files = {f.name: f for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file}
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()

    def add(name: str) -> None:
        if name in added:
            return
        for dep in files[name].dependency:
            add(dep)
        pool.Add(files[name])
        added.add(name)

    for name in files:
        add(name)
    cls: type[Message] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    return cls


def decode(schema_name: str, descriptor_set: bytes, data: bytes) -> Any:
    """A message of `schema_name` parsed from `data` (fails if it does not parse)."""
    msg = message_class(schema_name, descriptor_set)()
    msg.ParseFromString(data)
    return msg


def metadata(entity: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in entity.metadata}


@dataclass(frozen=True)
class MessageData:
    """A server's binary MessageData frame: opcode 0x01, subscription id (u32 LE), log time
    (u64 LE, ns), then the message."""

    subscription: int
    log_time: int
    data: bytes

    @classmethod
    def parse(cls, frame: bytes) -> MessageData:
        assert frame[0] == 0x01, f"not a MessageData frame: opcode {frame[0]}"
        subscription, log_time = struct.unpack_from("<IQ", frame, 1)
        return cls(subscription, log_time, frame[13:])
