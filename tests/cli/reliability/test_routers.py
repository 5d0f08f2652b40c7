"""Several routers, one per host (network namespaces), as checks (cli/reliability/routers.py):
joined as a chain or a full mesh, the mission equals the reference, and in real time its maps
stay sound. Skipped where network namespaces cannot be used."""

from __future__ import annotations

import pytest

from coopsense.cli.reliability import routers
from coopsense.cli.reliability.netns import CHAIN, MESH
from tests.cli.reliability.netns_support import run

pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,
    pytest.mark.timeout(300),
    pytest.mark.usefixtures("no_namespace_left"),
]


def test_a_router_per_host_joined_as_a_chain_equals_the_reference() -> None:
    check = run(routers.routers_chain)
    assert check.measured["maps equal the reference's bit for bit"] is True
    # C's frames pass B's router: both links carried them.
    assert set(routers.carrying(CHAIN)) == {("a", "b"), ("b", "c")}


def test_a_router_per_host_joined_as_a_mesh_equals_the_reference() -> None:
    check = run(routers.routers_mesh)
    assert check.measured["maps equal the reference's bit for bit"] is True
    assert check.measured["books error"] != "nan"


def test_a_router_per_host_joined_as_a_chain_in_real_time_keeps_its_maps_sound() -> None:
    check = run(routers.routers_chain_realtime)
    # on the clock: the follower in A saw the ticks come at the rate, not as fast as lockstep's
    pace = check.measured["seconds from the world's first state to its last (nominal)"]
    paced, nominal = (float(x.strip("()")) for x in pace.split())
    assert paced >= 0.98 * nominal, pace
    for (x, y), at in ((("a", "b"), "A"), (("b", "c"), "B")):
        carried = check.measured[f"bytes over {x.upper()}-{y.upper()} (in / out at {at})"]
        assert min(int(n) for n in carried.split(" / ")) > routers.CROSSED


def test_the_links_a_mission_crosses_are_those_between_the_sensors_and_the_world() -> None:
    assert routers.carrying(CHAIN) == [("a", "b"), ("b", "c")]
    assert routers.carrying(MESH) == [("a", "b"), ("a", "c")]
    assert routers.carrying([("c", "a"), ("b", "a")]) == [("a", "c"), ("a", "b")]
    with pytest.raises(ValueError, match="does not reach A"):
        routers.carrying([("b", "c")])
