"""The built-in ratio filter written against the filter interface equals the built-in one to
the last bit: in the reference (vectorised against per-sensor Python) and in the emulator's
nodes, under loss. Plumbing tests: it runs the built-in's own step, so what is tested is that
the interface feeds it the same inputs in the same order (tests/agents/interface_support.py);
the Metropolis weights are checked by hand below, the maths answers to tests/agents/oracle.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import coopsense
from coopsense.agents import interface_ratio
from coopsense.agents.filter_loader import load_filter
from coopsense.agents.interface_ratio import RatioFilter, RatioNormalFilter
from tests.agents import interface_support

FILE = Path(interface_ratio.__file__).resolve()
AS_USER = {"RatioFilter": "ratio-weighted", "RatioNormalFilter": "ratio-normal"}


def scenario(ticks: int, loss: float) -> coopsense.Scenario:
    return interface_support.scenario(3, ticks, loss, ["ratio"], FILE, list(AS_USER))


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_interface_plumbing_in_the_reference_gives_it_the_built_ins_map(loss: float) -> None:
    interface_support.equal_in_the_reference(scenario(30, loss), AS_USER)


def test_the_interface_plumbing_in_the_nodes_gives_it_the_built_ins_map_under_loss() -> None:
    interface_support.equal_in_the_nodes(scenario(15, 0.3), AS_USER)


def test_a_sensor_with_no_mass_still_sends_its_degree_for_the_metropolis_weights() -> None:
    sc = coopsense.Scenario()
    a, b = RatioFilter(sc, 0), RatioFilter(sc, 1)
    a.sense(0, np.array([5]), np.array([2.0]), np.array([0.5]))
    b.sense(0, np.array([], dtype=np.int64), np.zeros(0), np.zeros(0))  # b read nothing
    a.begin_tick(0, np.array([1]))  # |N_a| = 1
    b.begin_tick(0, np.array([0, 2]))  # |N_b| = 2
    cells, arrays = b.frame(0, 1)
    a.receive(1, cells.astype(np.int64), arrays)
    a.end_round(0, 1)
    # eq 27: w_ab = 1 / (1 + max(1, 2)) = 1/3, so a keeps 2/3 of its (m / V, 1 / V) = (4, 2)
    assert np.allclose(
        a.ratio.consensus.state[0, 5], [4.0 * 2 / 3, 2.0 * 2 / 3], rtol=1e-15, atol=0
    )


def test_our_entry_points_name_it_as_a_user_would() -> None:
    assert load_filter("ratio_via_interface") is RatioFilter
    assert load_filter("ratio_normal_via_interface") is RatioNormalFilter
