"""Claims on sensor ids: the oldest live claim holds an id; names round-trip."""

import pytest

from coopsense.protocol.claims import Claim, refused
from coopsense.protocol.keys import KeyError_, Keys


def test_the_oldest_claim_holds_the_ids_both_claim() -> None:
    old = Claim.new([0, 1, 2], now_ns=1_000)
    new = Claim.new([0, 1, 2, 3, 4, 5], now_ns=2_000)
    live = {old, new}
    assert refused(new, live) == {0: old, 1: old, 2: old}
    assert refused(old, live) == {}


def test_of_two_claims_made_at_once_exactly_one_is_refused() -> None:
    for _ in range(50):  # the random tags decide; every judge decides the same way
        a, b = Claim.new([2, 3], now_ns=5), Claim.new([3, 4], now_ns=5)
        live = {a, b}
        assert (refused(a, live) == {}) != (refused(b, live) == {})


def test_claims_on_other_ids_refuse_nothing() -> None:
    old = Claim.new([0, 1], now_ns=1)
    assert refused(Claim.new([2, 3], now_ns=2), {old}) == {}


def test_a_claim_round_trips_through_its_key() -> None:
    keys = Keys("s")
    claim = Claim.new([4, 5, 6, 9], now_ns=123)
    assert Claim.parse(keys.claim_of(keys.claim(claim.name))) == claim


@pytest.mark.parametrize(
    "name", ["x/0-2", "00000000000000000123/0-2", "00000000000000000123-ab/2-0", "1-ab/0"]
)
def test_a_malformed_claim_is_refused(name: str) -> None:
    with pytest.raises(KeyError_):
        Claim.parse(name)
