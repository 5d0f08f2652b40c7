"""Several routers, one per host (network namespaces), as checks (cli/reliability/routers.py):
joined as a chain or a full mesh, the mission equals the reference; a link of the mesh cut and
mended mid-mission is ridden out. Skipped where network namespaces cannot be used."""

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
