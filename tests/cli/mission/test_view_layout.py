"""The Foxglove layout: the repo's file is the default swarm's, and it names only channels the
view and a recording have."""

from __future__ import annotations

import json
import re
from pathlib import Path

from coopsense.broker_sim import foxglove_view as fv
from coopsense.cli.mission.view_layout import layout
from coopsense.protocol.scenario import Scenario

REPO_LAYOUT = Path(__file__).parents[3] / "docs" / "foxglove" / "coopsense.json"


def test_the_repos_layout_is_the_default_swarms() -> None:
    assert json.loads(REPO_LAYOUT.read_text()) == layout("default", Scenario())


def test_every_topic_it_names_is_a_channel_of_the_view() -> None:
    text = json.dumps(layout("lab", Scenario()))
    named = set(re.findall(r"coopsense/lab/[A-Za-z0-9_/]+", text))
    channels = {fv.SENSORS, fv.LINKS, fv.LEADER, fv.TRUTH, fv.CENTRALIZED, fv.SHOWN, fv.COUNTERS}
    assert named == {f"coopsense/lab/{c}" for c in channels}
