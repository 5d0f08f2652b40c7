import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopsense.protocol.keys import KeyError_, Keys, check_swarm, ids_of, spec_of


def test_every_per_host_key_parses_back_with_the_hosts_ids() -> None:
    keys = Keys("alpha")
    for build, kind in [
        (keys.tick, "tick"),
        (keys.control, "control"),
        (keys.tx, "tx"),
        (keys.rx, "rx"),
    ]:
        assert keys.host_of(build("0-2,7")) == (kind, "0-2,7", [0, 1, 2, 7])
    assert keys.sensor_of(keys.agent_map(17)) == 17


@given(st.sets(st.integers(0, 300), min_size=1, max_size=40))
def test_a_host_is_named_by_its_ids_and_the_name_gives_them_back(ids: set[int]) -> None:
    name = spec_of(ids)
    assert ids_of(name) == sorted(ids)
    # ranges where the ids run on, single ids elsewhere
    runs = sum(1 for i in ids if i - 1 not in ids)
    assert name.count(",") == runs - 1


@pytest.mark.parametrize("name", ["", "a", "3-1", "1,0", "0-1,2", "0,,1", "1-", "-1", "0-2-4"])
def test_a_name_that_is_not_a_canonical_spec_is_refused(name: str) -> None:
    with pytest.raises(KeyError_):
        ids_of(name)


@pytest.mark.parametrize(
    "key",
    [
        "coopsense/beta/radio/tx/1",
        "coopsense/alpha/radio/tx/x",
        "coopsense/alpha/radio/zz/1",
        "coopsense/alpha/world/state",
        "other/alpha/radio/tx/1",
        "coopsense/alpha/radio/tx/-1",
        "coopsense/alpha/radio/tx/2-1",
        "coopsense/alpha/agent/1/map",
    ],
)
def test_foreign_or_malformed_host_keys_are_refused(key: str) -> None:
    with pytest.raises(KeyError_):
        Keys("alpha").host_of(key)


@pytest.mark.parametrize(
    "key",
    ["coopsense/alpha/radio/tx/1", "coopsense/alpha/agent/x/map", "coopsense/beta/agent/1/map"],
)
def test_only_a_sensors_map_key_names_a_sensor(key: str) -> None:
    with pytest.raises(KeyError_):
        Keys("alpha").sensor_of(key)


def test_swarm_names_cannot_hold_wildcards() -> None:
    for bad in ("a/b", "*", "a**", ""):
        with pytest.raises(KeyError_):
            check_swarm(bad)
