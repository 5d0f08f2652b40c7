"""What the tests of our filters written against the filter interface share: a scenario that
runs a built-in filter and its interface copies, and the checks that their maps are equal.

These are tests of the interface's plumbing, not of the filters' math: each copy runs the same
step as its built-in (the same class: `PaperConsensus`, the ratio filter's, the streaming
filter's), so equal maps show that the interface hands a user's filter the same inputs, in the
same order, as the node gives its built-ins (readings, beacons, neighbours, frames, late frames,
checkpoints), and carries what it sends to the right receivers. That the math is the paper's is
tested against independent figures in tests/agents/test_consensus.py, test_streaming.py and
tests/broker_sim/."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

import coopsense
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
    nodes, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2)
    assert sum(radio.dropped.values()) > 0  # the loss decided something
    for node in nodes:
        maps = node.maps()
        assert node.counts["frames-in"] > 0
        assert not [k for k in node.counts if k.startswith("user-")]  # nothing refused
        for user, built_in in as_user.items():
            assert np.isfinite(maps[built_in][0]).any()
            assert np.array_equal(maps[user][0], maps[built_in][0], equal_nan=True), user
