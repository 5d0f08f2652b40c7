"""The paper's filters written against the filter interface (a beacon part, then rounds) equal
the built-in ones to the last bit: in the reference (vectorised against per-sensor Python) and
in the emulator's nodes, under loss. Plumbing tests: each runs the built-ins' own maths
(`agents.tick_filters.PaperRows`), so what is tested is that the interface feeds it the same
inputs in the same order (tests/agents/interface_support.py); the maths answers to
tests/agents/oracle.py."""

from __future__ import annotations

from pathlib import Path

import pytest

import coopsense
from coopsense.agents import interface_paper
from coopsense.agents.filter_loader import load_filter
from tests.agents import interface_support

FILE = Path(interface_paper.__file__).resolve()
AS_USER = {
    "Design1Filter": "design1-weighted",
    "Design1NormalFilter": "design1-normal",
    "Design2Filter": "design2-weighted",
    "Design2NormalFilter": "design2-normal",
}


def scenario(ticks: int, loss: float) -> coopsense.Scenario:
    return interface_support.scenario(8, ticks, loss, ["design1", "design2"], FILE, list(AS_USER))


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_interface_plumbing_in_the_reference_gives_them_the_built_ins_maps(loss: float) -> None:
    interface_support.equal_in_the_reference(scenario(30, loss), AS_USER)


def test_the_interface_plumbing_in_the_nodes_gives_them_the_built_ins_maps_under_loss() -> None:
    interface_support.equal_in_the_nodes(scenario(15, 0.3), AS_USER)


def test_our_entry_points_name_them_as_a_user_would() -> None:
    for name in AS_USER:
        point = name.removesuffix("Filter").replace("Normal", "_normal").lower()
        assert load_filter(f"{point}_via_interface") is getattr(interface_paper, name)
