"""examples/gossip_filter.py: a user filter from one file, run in the reference and in the
emulator alike, with no edit of ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import coopsense
from coopsense.broker_sim.lockstep import run_lockstep_inprocess, swarm_maps

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "gossip_filter.py"
SPEC = f"{EXAMPLE}:Gossip"


def scenario(ticks: int = 100, loss: float = 0.2) -> coopsense.Scenario:
    return coopsense.Scenario.model_validate(
        {
            "seed": 5,
            "ticks": ticks,
            "sensors": {"count": 6},
            "radio": {"loss": {"model": "bernoulli", "p": loss}},
            "consensus": {"user_filters": [SPEC]},
        }
    )


def test_the_example_is_one_file_of_under_80_lines() -> None:
    assert len(EXAMPLE.read_text().splitlines()) < 80


def test_its_map_is_in_the_reference_beside_the_built_in_ones_and_better_than_nothing() -> None:
    sc = scenario()
    ref = coopsense.simulate(sc)
    assert list(ref.maps) == ["stream", "Gossip"]
    truth = coopsense.truth(sc)[ref.observed]
    gossip = coopsense.rmse(ref.maps["Gossip"], sc, ref.observed)
    # the field's std is the RMSE of the best constant map; the centralized map is the bar
    assert (gossip < truth.std()).all(), (gossip, truth.std())
    assert (gossip < 1.5 * coopsense.rmse(ref.centralized, sc, ref.observed)).all()
    assert (~np.isnan(ref.maps["Gossip"][:, ref.observed])).mean() > 0.5


def test_the_in_process_emulator_equals_the_reference_bit_for_bit_under_loss() -> None:
    sc = scenario(ticks=12)
    ref = coopsense.simulate(sc)
    swarm, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2)
    assert int(radio.dropped.sum()) > 0  # the loss decided something
    emulated = swarm_maps(swarm, sc.sensors.count)["Gossip"][0]
    assert np.array_equal(emulated, ref.maps["Gossip"], equal_nan=True)
    assert sum(h[i].counts["frames-in"] for h in swarm for i in h.ids) > 0


@pytest.mark.slow
def test_over_zenoh_in_lockstep_its_maps_equal_the_references_bit_for_bit() -> None:
    sc = scenario(ticks=30)
    live = coopsense.emulate(sc, procs=2)
    ref = coopsense.simulate(sc)
    assert np.array_equal(live.trajectory, ref.trajectory)
    assert not np.isnan(live.maps["Gossip"]).all()
    assert np.array_equal(live.maps["Gossip"], ref.maps["Gossip"], equal_nan=True)
