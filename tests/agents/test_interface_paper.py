"""The paper's filters written against the filter interface (a beacon part, then rounds) equal
the built-in ones to the last bit: in the reference (vectorised against per-sensor Python) and
in the emulator's nodes, under loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import coopsense
from coopsense.agents import interface_paper
from coopsense.agents.filter_loader import load_filter
from coopsense.broker_sim.lockstep import run_lockstep_inprocess

FILE = Path(interface_paper.__file__).resolve()
AS_USER = {
    "Design1Filter": "design1-weighted",
    "Design1NormalFilter": "design1-normal",
    "Design2Filter": "design2-weighted",
    "Design2NormalFilter": "design2-normal",
}


def scenario(ticks: int, loss: float) -> coopsense.Scenario:
    return coopsense.Scenario.model_validate(
        {
            "seed": 8,
            "ticks": ticks,
            "sensors": {"count": 7},
            "radio": {"loss": {"model": "bernoulli", "p": loss}},
            "consensus": {
                "maps": ["design1", "design2"],
                "user_filters": [f"{FILE}:{name}" for name in AS_USER],
            },
        }
    )


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_in_the_reference_they_equal_the_vectorised_built_ins(loss: float) -> None:
    ref = coopsense.simulate(scenario(60, loss))
    for user, built_in in AS_USER.items():
        assert np.isfinite(ref.maps[built_in]).any()  # the filter made a map to compare
        assert np.array_equal(ref.maps[user], ref.maps[built_in], equal_nan=True), user


def test_in_the_nodes_they_equal_the_built_ins_under_loss() -> None:
    sc = scenario(15, 0.3)
    nodes, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2)
    assert sum(radio.dropped.values()) > 0  # the loss decided something
    for node in nodes:
        maps = node.maps()
        assert node.counts["frames-in"] > 0
        assert not [k for k in node.counts if k.startswith("user-")]  # nothing refused
        for user, built_in in AS_USER.items():
            assert np.isfinite(maps[built_in][0]).any()
            assert np.array_equal(maps[user][0], maps[built_in][0], equal_nan=True), user


def test_our_entry_points_name_them_as_a_user_would() -> None:
    for name in AS_USER:
        point = name.removesuffix("Filter").replace("Normal", "_normal").lower()
        assert load_filter(f"{point}_via_interface") is getattr(interface_paper, name)
