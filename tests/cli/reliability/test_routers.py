"""Several routers, one per host (network namespaces), as checks (cli/reliability/routers.py):
joined as a chain or a full mesh, the mission equals the reference, and in real time its maps
stay sound; a link of the mesh cut and mended mid-mission is ridden out, and so is the chain cut
in two (a real partition), which heals. Skipped where network namespaces cannot be used."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import pytest

from coopsense.cli.reliability import routers
from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.netns import CHAIN, MESH, Hosts, NetnsUnavailableError

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture(autouse=True)
def no_namespace_left() -> Iterator[None]:
    """Every namespace a check made (cs-<our pid>-...) is gone when it returns."""
    yield
    ours = f"cs-{os.getpid()}-"
    left = [name for name in Hosts.existing() if name.startswith(ours)]
    assert not left, f"namespaces outlived the check: {left}"


def run(check: Callable[[], Check]) -> Check:
    try:
        done = check()
    except NetnsUnavailableError as err:
        pytest.skip(f"network namespaces cannot be used here: {err}")
    detail = f"{done.name}: {done.measured}"
    assert done.happened, f"the layout or the fault was not seen: {detail}"
    assert done.held, f"the criterion did not hold: {detail}"
    return done


def test_a_router_per_host_joined_as_a_chain_equals_the_reference() -> None:
    check = run(routers.routers_chain)
    assert check.measured["maps equal the reference's (1e-9)"] is True
    # C's frames pass B's router: both links carried them.
    assert set(routers.carrying(CHAIN)) == {("a", "b"), ("b", "c")}


def test_a_router_per_host_joined_as_a_mesh_equals_the_reference() -> None:
    check = run(routers.routers_mesh)
    assert check.measured["maps equal the reference's (1e-9)"] is True
    assert check.measured["books error"] != "nan"


def test_a_router_per_host_joined_as_a_chain_in_real_time_keeps_its_maps_sound() -> None:
    check = run(routers.routers_chain_realtime)
    assert "real time, 4 ticks/s" in check.injected
    for (x, y), at in ((("a", "b"), "A"), (("b", "c"), "B")):
        carried = check.measured[f"bytes over {x.upper()}-{y.upper()} (in / out at {at})"]
        assert min(int(n) for n in carried.split(" / ")) > routers.CROSSED


def test_a_partition_between_routers_is_ridden_out_and_heals() -> None:
    check = run(routers.routers_partition)
    measured = check.measured
    assert measured["B-C seen down, then up"] == "True, True"
    # C's sensors were cut off (gone, out of A's reach), then back; A reached only B's.
    assert measured["sensors declared gone / back (the world's log)"] == "3-5 / 3-5"
    assert measured["sensors reached from C during the cut (at tick)"].startswith("3-5 (")
    assert measured["sensors reached from A before the heal (at tick)"].startswith("0-2 (")
    assert measured["C's sensors rejoined from a checkpoint"] == 3


def test_a_link_between_routers_cut_and_mended_mid_mission_is_ridden_out() -> None:
    check = run(routers.routers_cut)
    assert check.measured["A-B seen down, then up"] == "True, True"
    assert check.measured["maps equal the reference's (1e-9)"] is True


def test_the_links_a_mission_crosses_are_those_between_the_sensors_and_the_world() -> None:
    assert routers.carrying(CHAIN) == [("a", "b"), ("b", "c")]
    assert routers.carrying(MESH) == [("a", "b"), ("a", "c")]
    assert routers.carrying([("c", "a"), ("b", "a")]) == [("a", "c"), ("a", "b")]
    with pytest.raises(ValueError, match="does not reach A"):
        routers.carrying([("b", "c")])
