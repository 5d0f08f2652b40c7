"""What the tests of our filters written against the filter interface share: a scenario that
runs a built-in filter and its interface copies, and the checks that their maps are equal.

These are tests of the interface's plumbing, not of the filters' maths: each copy runs the
same maths as its built-in, so equal maps show that the interface hands a user's filter the
same inputs, in the same order, as the node gives its built-ins (readings, beacons, neighbours,
frames, late frames, checkpoints), and carries what it sends to the right receivers. The maths
answers to independent figures: tests/agents/oracle.py (written from DESIGN.md, through
test_sensor_rows.py) and tests/agents/test_consensus.py."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

import coopsense
from coopsense.agents.nodes import SensorNodes
from coopsense.broker_sim.lockstep import run_lockstep_inprocess


def scenario(
    seed: int, ticks: int, loss: float, maps: Sequence[str], file: Path, classes: Sequence[str]
) -> coopsense.Scenario:
    """7 sensors running `maps` and, as user filters, `classes` of `file`, under `loss`."""
    return coopsense.Scenario.model_validate(
        {
            "seed": seed,
            "ticks": ticks,
            "sensors": {"count": 7},
            "radio": {"loss": {"model": "bernoulli", "p": loss}},
            "consensus": {
                "maps": list(maps),
                "user_filters": [f"{file}:{name}" for name in classes],
            },
        }
    )


def equal_in_the_reference(sc: coopsense.Scenario, as_user: Mapping[str, str]) -> None:
    """Each user map of `as_user` (user map -> built-in map) equals its built-in, bit for bit:
    the reference hands the interface what the vectorised built-ins take."""
    ref = coopsense.simulate(sc)
    for user, built_in in as_user.items():
        assert np.isfinite(ref.maps[built_in]).any()  # the filter made a map to compare
        assert np.array_equal(ref.maps[user], ref.maps[built_in], equal_nan=True), user


def equal_in_the_nodes(sc: coopsense.Scenario, as_user: Mapping[str, str]) -> None:
    """The same in every node of an in-process lockstep mission; its loss dropped frames."""
    swarm, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2)
    assert int(radio.dropped.sum()) > 0  # the loss decided something
    for nodes in swarm:
        for i in nodes.ids:
            check_sensor(nodes, i, as_user)


def check_sensor(nodes: SensorNodes, i: int, as_user: Mapping[str, str]) -> None:
    """Sensor i heard frames, its user filters refused nothing, and their maps equal their
    built-ins'."""
    maps, counts = nodes.maps(i), nodes[i].counts
    assert counts["frames-in"] > 0
    assert not [k for k in counts if k.startswith("user-")]  # nothing refused
    for user, built_in in as_user.items():
        assert np.isfinite(maps[built_in][0]).any()
        assert np.array_equal(maps[user][0], maps[built_in][0], equal_nan=True), user
