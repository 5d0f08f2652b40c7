"""Fig 4's consensus demo: ten sensors around one cell, each filter run to its limit."""

from __future__ import annotations

import numpy as np
import pytest

from coopsense.broker_sim.consensus_demo import (
    FIG4_PLOT_ITERATIONS,
    FIG4_SENSORS,
    FIG4_TOLERANCE,
    consensus_demo,
)
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.metrics import largest_component_fraction
from coopsense.protocol.scenario import Scenario, parse_scenario

# 10 sensors on a 13 x 13 grid over [-3, 3]^2, as in the reproduce command's test.
SMALL = {
    "name": "small",
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 13, "cells_y": 13},
    "sensors": {"count": 10, "start_corner": [-3, -3]},
}


@pytest.fixture(scope="module")
def small_scenario() -> Scenario:
    return parse_scenario(SMALL)


def test_demo_network_is_connected_and_observes_the_cell(small_scenario: Scenario) -> None:
    demo = consensus_demo(small_scenario)
    s = small_scenario.sensors
    assert demo.positions.shape == (FIG4_SENSORS, 2)
    assert np.all(np.linalg.norm(demo.positions - demo.cell, axis=1) <= s.sensing_range)
    src, dst = directed_edges(demo.positions, s.comm_range)
    once = src < dst
    assert largest_component_fraction(FIG4_SENSORS, src[once], dst[once]) == 1.0
    # the same seed places the same network
    assert np.array_equal(consensus_demo(small_scenario).positions, demo.positions)


def test_demo_counts_iterations_where_the_error_crosses_tolerance(
    small_scenario: Scenario,
) -> None:
    demo = consensus_demo(small_scenario)
    for name, needed in demo.iterations.items():
        assert needed is not None, name
        errors = demo.errors[name]
        assert errors[needed] < FIG4_TOLERANCE, name
        assert np.all(errors[:needed] >= FIG4_TOLERANCE), name
        # the plotted history starts at the readings and is what the errors were measured on
        history = demo.histories[name]
        assert len(history) == FIG4_PLOT_ITERATIONS + 1, name
        assert np.allclose(history[0], demo.reading), name
        measured = np.max(np.abs(history - demo.limits[name]), axis=1)
        assert np.allclose(measured, errors[: len(history)]), name


def test_demo_limits_are_the_three_averages(small_scenario: Scenario) -> None:
    demo = consensus_demo(small_scenario)
    inv = 1.0 / demo.variance
    assert demo.limits["design1"] == pytest.approx(float(demo.reading.mean()))
    assert demo.limits["ratio"] == pytest.approx(float(np.sum(demo.reading * inv) / inv.sum()))
    # design 2 weights by degree, so it lands on neither
    assert demo.limits["design2"] != pytest.approx(demo.limits["design1"], abs=1e-6)
    assert demo.limits["design2"] != pytest.approx(demo.limits["ratio"], abs=1e-6)
    # the paper's claim (fig 4): design 2 converges faster than design 1
    assert demo.iterations["design2"] is not None
    assert demo.iterations["design1"] is not None
    assert demo.iterations["design2"] < demo.iterations["design1"]


def test_seed_override_changes_the_demo(small_scenario: Scenario) -> None:
    other = parse_scenario({**SMALL, "seed": 7})
    assert not np.array_equal(
        consensus_demo(other).positions, consensus_demo(small_scenario).positions
    )
