"""What a swarm's replies make of a snapshot: the variant shown, map errors and disagreement."""

from __future__ import annotations

import io
from collections import Counter

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from rich.console import Console

from coopsense.cli.mission.snapshot import (
    Replies,
    ShownMap,
    Snapshot,
    build_snapshot,
    pick_variant,
    snapshot_schema,
)
from coopsense.cli.reports.watch_table import render
from coopsense.protocol.messages import RadioStats
from coopsense.protocol.scenario import Scenario
from tests.swarms import SMALL, reply_of


def test_the_variant_is_the_scenarios_default_filter_else_the_first() -> None:
    def default(filt: str) -> Scenario:
        return Scenario.model_validate({"consensus": {"maps": "all", "default_variant": filt}})

    have = ["design1-weighted", "ratio-weighted", "ratio-normal", "stream"]
    assert pick_variant(default("ratio"), have) == "ratio-weighted"
    assert pick_variant(default("stream"), have) == "stream"  # no temporal update: bare name
    assert pick_variant(default("design2"), have) == "design1-weighted"
    assert pick_variant(default("ratio"), []) is None


def test_map_error_and_disagreement_follow_their_definitions() -> None:
    sc = Scenario.model_validate(
        {**SMALL, "sensors": {"count": 3}, "consensus": {"maps": "all", "default_variant": "ratio"}}
    )
    c = sc.grid.n_cells
    centre = np.full(c, np.nan)
    centre[:4] = [1.0, 2.0, 3.0, 4.0]
    a = np.full(c, np.nan)
    a[:3] = [1.0, 2.0, 5.0]  # cell 2 off by 2, cell 3 unknown (counts as 0, so off by 4)
    b = np.full(c, np.nan)
    b[:3] = [3.0, 2.0, 1.0]
    replies = Replies(
        maps={
            0: reply_of("sensor/0", {"design1-weighted": b, "ratio-weighted": a}),
            1: reply_of("sensor/1", {"design1-weighted": a, "ratio-weighted": b}),
        },
        fusion=reply_of("fusion", {"centralized": centre}),
        radio=RadioStats(
            sent=np.zeros(3, "<i8"),
            sent_bytes=np.array([5000, 0, 0], "<i8"),
            delivered=np.zeros(3, "<i8"),
            dropped=np.array([4, 0, 1], "<i8"),
            channel=np.array([7, 0, 0], "<i8"),
            rejected={},
        ),
    )
    snap = build_snapshot(sc, "s", replies, {"sensor/0", "sensor/2", "fusion/0"})
    assert snap.variant == "ratio-weighted"  # the scenario's default filter, weighted update
    r0, r1, r2 = snap.rows
    assert r0.map_error == pytest.approx(np.sqrt((0 + 0 + 4 + 16) / 4))
    assert r0.known == pytest.approx(0.75)
    # the mean map is [2, 2, 3]: sensor 0 is off by [1, 0, 2], sensor 1 by [1, 0, 2]
    assert r0.disagreement == pytest.approx(np.sqrt(5 / 3))
    assert r1.disagreement == pytest.approx(np.sqrt(5 / 3))
    assert (r0.alive, r1.alive, r2.alive) == (True, False, True)
    assert r0.dropped == 4
    assert r0.bytes_out == 5000
    assert r0.channel == 7  # lost to its channel, apart from what loss dropped
    assert r2 == type(r2)(id=2, alive=True)  # a token, no reply: alive, nothing else
    assert snap.parts == {"world": False, "radio": False, "fusion": True}
    assert snap.fusion_known == 4


def test_the_table_shows_dashes_for_a_sensor_that_did_not_answer() -> None:
    sc = Scenario.model_validate({**SMALL, "sensors": {"count": 2}})
    snap: Snapshot = build_snapshot(
        sc, "s", Replies(malformed=Counter({"wrong-grid": 2})), {"sensor/1"}
    )
    console = Console(width=100, record=True, file=io.StringIO())
    console.print(render(snap))
    text = console.export_text()
    lines = [ln.split() for ln in text.splitlines() if ln.strip()[:1].isdigit()]
    assert lines[0][:3] == ["0", "gone", "-"]
    assert lines[1][:3] == ["1", "alive", "-"]
    assert set(lines[1][2:]) == {"-"}
    caption = " ".join(text.split())
    assert "2 malformed replies skipped (wrong-grid 2)" in caption
    assert "is --scenario the one the swarm runs?" in caption


def test_the_json_document_is_valid_under_its_schema_and_names_the_shown_map() -> None:
    sc = Scenario.model_validate({**SMALL, "sensors": {"count": 2}})
    c = sc.grid.n_cells
    replies = Replies(
        maps={0: reply_of("sensor/0", {"stream": np.arange(c, dtype=float)}, tick=5)},
        fusion=reply_of("fusion", {"centralized": np.arange(c, dtype=float)}, tick=5),
    )
    snap = build_snapshot(sc, "s", replies, {"sensor/0", "world/0"})
    schema = snapshot_schema()
    Draft202012Validator.check_schema(schema)
    plain = snap.to_json()
    Draft202012Validator(schema).validate(plain)  # what `watch --json` prints
    shown = snap.to_json(ShownMap(0, "stream", 5))
    Draft202012Validator(schema).validate(shown)
    assert shown["shown"] == {"sensor": 0, "variant": "stream", "tick": 5}
    assert shown["sensors"][1] == {**shown["sensors"][1], "id": 1, "alive": False, "tick": None}
    bad = {k: v for k, v in plain.items() if k != "sensors"}
    assert not Draft202012Validator(schema).is_valid(bad)
    assert not Draft202012Validator(schema).is_valid({**plain, "n": "two"})
