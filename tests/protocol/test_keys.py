import pytest

from protocol.keys import KeyError_, Keys, check_swarm


def test_every_per_sensor_key_parses_back() -> None:
    keys = Keys("alpha")
    for build, kind in [
        (keys.tick, "tick"),
        (keys.control, "control"),
        (keys.tx, "tx"),
        (keys.rx, "rx"),
        (keys.agent_map, "map"),
    ]:
        assert keys.sensor_of(build(17)) == (kind, 17)


@pytest.mark.parametrize(
    "key",
    [
        "coopsense/beta/radio/tx/1",
        "coopsense/alpha/radio/tx/x",
        "coopsense/alpha/radio/zz/1",
        "coopsense/alpha/world/state",
        "other/alpha/radio/tx/1",
        "coopsense/alpha/radio/tx/-1",
    ],
)
def test_foreign_or_malformed_keys_are_refused(key: str) -> None:
    with pytest.raises(KeyError_):
        Keys("alpha").sensor_of(key)


def test_swarm_names_cannot_hold_wildcards() -> None:
    for bad in ("a/b", "*", "a**", ""):
        with pytest.raises(KeyError_):
            check_swarm(bad)
