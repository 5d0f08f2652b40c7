"""A link between routers cut and mended, as checks (cli/reliability/router_cuts.py): a link of
the mesh is ridden out, and so is the chain cut in two (a real partition), which heals. Skipped
where network namespaces cannot be used."""

from __future__ import annotations

import pytest

from coopsense.cli.reliability import router_cuts
from tests.cli.reliability.netns_support import run

pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,
    pytest.mark.timeout(300),
    pytest.mark.usefixtures("no_namespace_left"),
]


def test_a_partition_between_routers_is_ridden_out_and_heals() -> None:
    check = run(router_cuts.routers_partition)
    measured = check.measured
    assert measured["B-C seen down, then up"] == "True, True"
    # C's sensors were cut off (gone, out of A's reach), then back; A reached only B's.
    assert measured["sensors declared gone / back (the world's log)"] == "3-5 / 3-5"
    assert measured["sensors reached from C during the cut (at tick)"].startswith("3-5 (")
    assert measured["sensors reached from A before the heal (at tick)"].startswith("0-2 (")
    assert measured["C's sensors rejoined from a checkpoint"] == 3


def test_a_link_between_routers_cut_and_mended_mid_mission_is_ridden_out() -> None:
    check = run(router_cuts.routers_cut)
    assert check.measured["A-B seen down, then up"] == "True, True"
    assert check.measured["maps equal the reference's bit for bit"] is True
