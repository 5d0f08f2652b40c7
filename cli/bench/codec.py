"""Benchmark of the hot path's per-frame costs, on real frames of the paper mission.

The frames are the ones the sensors of the paper mission send (the sans-IO twin of the
emulator, `broker_sim.lockstep`, with the default maps), taken from the first 10% of the
mission's ticks and from the last 10%. For each set it times, per frame and in microseconds of
this machine, the work of our own Python (Zenoh's put and delivery aside):

- encode: the sender's `RoundFrame.encode`;
- parse and check: a receiver's `read` (the structure, then every value against the swarm);
- radio: the radio's own work for one frame, as its shell does it: take it out of its host's
  batch with the others and check them all (`inbound.frames_sent`), give it its slot, and its
  share of deciding the round and building the deliveries it goes out in.

Each figure is the best of `repeats` passes over all the frames, which filters out other
processes' interference on a busy machine more than it flatters.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.radio_model import RadioModel
from coopsense.protocol.checks import Context
from coopsense.protocol.codec import decode
from coopsense.protocol.frame_batch import delivery_bytes
from coopsense.protocol.frames import Batch, RoundFrame, batch, read
from coopsense.protocol.inbound import RejectLog, frames_sent
from coopsense.protocol.messages import WorldState
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.wire import peek

Slot = tuple[int, int]


def mission_frames(
    scenario: Scenario, ticks: int
) -> tuple[dict[Slot, list[bytes]], dict[int, bytes]]:
    """Every round frame the sensors send in the first `ticks` ticks, by (tick, round), and
    the world's state of each tick (as bytes)."""
    frames: dict[Slot, list[bytes]] = {}
    states: dict[int, bytes] = {}

    def tally(kind: str, data: bytes) -> None:
        if kind == "world/state":
            states[len(states)] = data
        elif kind == "radio/tx":
            for _, raw in Batch.from_bytes(data).messages():
                head = peek(raw)
                if head is not None and head.kind == RoundFrame.LAYOUT.kind:
                    frames.setdefault((head.tick, head.round), []).append(bytes(raw))

    run_lockstep_inprocess(scenario, ticks, tally)
    return frames, states


def _best(work: Callable[[], object], count: int, repeats: int) -> float:
    """Microseconds per item of the best of `repeats` runs of `work` over `count` items."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - start)
    return 1e6 * best / max(1, count)


def _radio_work(
    scenario: Scenario, slots: dict[Slot, list[bytes]], states: dict[int, bytes]
) -> Callable[[], object]:
    """What the radio's shell does with these frames, slot by slot, as hosts batch them."""
    ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
    hosts = [list(h) for h in np.array_split(np.arange(scenario.sensors.count), 2)]
    batches = {
        slot: [batch([(peek_sender(f), f) for f in frames if peek_sender(f) in h]) for h in hosts]
        for slot, frames in slots.items()
    }

    rejects = RejectLog("bench")
    host_ids = [np.array(h, dtype=np.int64) for h in hosts]

    def work() -> None:
        radio = RadioModel(scenario)
        for (tick, round_), sent in batches.items():
            if tick not in radio.positions:
                radio.on_state(decode(states[tick], WorldState))
            for data, host in zip(sent, hosts, strict=True):
                got = read(data, (Batch,), ctx)
                for (t, r), frames in frames_sent(got, set(host), ctx, rejects, "tx").items():
                    for sender, raw in frames:
                        radio.on_frame(sender, t, r, raw)
            decided = radio.deliver(tick, round_)
            for ids in host_ids:
                heard = np.isin(decided.dst, ids)
                receivers = decided.receivers[np.isin(decided.receivers, ids)]
                dst, src = decided.dst[heard], decided.src[heard]
                delivery_bytes(tick, round_, receivers, dst, src, decided.frames)

    return work


def peek_sender(frame: bytes) -> int:
    head = peek(frame)
    return -1 if head is None else head.ident


def _measure(
    scenario: Scenario, slots: dict[Slot, list[bytes]], states: dict[int, bytes], repeats: int
) -> dict[str, Any]:
    ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
    frames = [f for fs in slots.values() for f in fs]
    parsed = [RoundFrame.from_bytes(f) for f in frames]
    built = [
        RoundFrame(m.sender, m.tick, dict(m.blocks), round_=m.round, degree=m.degree)
        for m in parsed
    ]
    n = len(frames)
    encode_us = _best(lambda: [m.encode() for m in built], n, repeats)
    read_us = _best(lambda: [read(f, (RoundFrame,), ctx) for f in frames], n, repeats)
    radio_us = _best(_radio_work(scenario, slots, states), n, repeats)
    return {
        "frames": n,
        "mean_bytes": float(np.mean([len(f) for f in frames])),
        "mean_cells": float(np.mean([len(m.get("stream.cells")) for m in parsed])),
        "encode_us": encode_us,
        "parse_and_check_us": read_us,
        "codec_us": encode_us + read_us,
        "radio_us": radio_us,
    }


def bench_codec(repeats: int = 5) -> dict[str, Any]:
    """Per-frame costs early and late in the paper mission (see the module docstring)."""
    scenario = Scenario()
    total = mission_ticks(scenario)
    slots, states = mission_frames(scenario, total)
    tenth = max(1, total // 10)
    early = {s: f for s, f in slots.items() if s[0] < tenth}
    late = {s: f for s, f in slots.items() if s[0] >= total - tenth}
    return {
        "ticks": total,
        "rows": [
            {"frames of": "first 10% of ticks", **_measure(scenario, early, states, repeats)},
            {"frames of": "last 10% of ticks", **_measure(scenario, late, states, repeats)},
        ],
        "targets": {
            "codec_us": 50.0,
            "codec_goal_us": 30.0,
            "radio_us": 10.0,
            "radio_goal_us": 5.0,
        },
    }
