"""The paper's claims over seeds: each verdict from the interval of its paired measure."""

from __future__ import annotations

from coopsense.cli.sweep.claims import Claim, paper_claims
from coopsense.cli.sweep.mission import Outcome


def outcome(k: int, ratios: dict[str, float]) -> Outcome:
    maps: dict[str, dict[str, float | None]] = {n: {"rmse_ratio": r} for n, r in ratios.items()}
    return Outcome(k, 1.0, {**maps, "centralized": {"rmse_ratio": 1.0}})


def by_claim(claims: list[Claim]) -> dict[str, str]:
    return {c.claim.split(":")[0]: c.verdict for c in claims}


def test_claims_that_the_seeds_settle_and_those_they_do_not() -> None:
    # design 2's weighted update always 0.2 worse than its normal average (settled); design
    # 1's two equal but for noise of both signs (not settled); a map within 1e-3 of the centre
    outcomes = [
        outcome(
            k,
            {
                "design1-weighted": 2.0 + d,
                "design1-normal": 2.0,
                "design2-weighted": 1.4 + d,
                "design2-normal": 1.2 + d,
                "stream": 1.0 + d / 10,
            },
        )
        for k, d in enumerate([0.01, -0.01, 0.02, -0.02])
    ]
    iterations = [{"design1": 2000 + 10 * k, "design2": 8, "ratio": 9} for k in range(4)]
    claims = paper_claims(outcomes, iterations, 200_000)
    verdicts = by_claim(claims)
    assert verdicts["design 2 converges faster than design 1 (fig 4)"] == (
        "settled: design 2 is faster"
    )
    assert verdicts["design1"] == "not settled by 4 seeds"
    # design2 gives two claims: weighted against normal first, then its maps against the centre
    design2 = [c for c in claims if c.claim.startswith("design2:")]
    assert design2[0].verdict == "settled: the normal average is better"
    assert design2[0].first == 1.4 + 0.01 - (1.2 + 0.01)
    stream = next(c for c in claims if c.claim.startswith("stream:"))
    assert stream.verdict == "not settled by 4 seeds"
    d1w = next(c for c in claims if c.claim.startswith("design1-weighted:"))
    assert d1w.verdict == "settled: worse than the centre's"
    assert not any(c.claim.startswith("centralized") for c in claims)
    assert not any(c.claim.startswith("ratio:") for c in claims)  # ratio did not run


def test_fig4_counts_a_filter_that_did_not_converge_as_the_cap() -> None:
    outcomes = [outcome(k, {"stream": 1.0}) for k in range(3)]
    iterations = [{"design1": None, "design2": 8, "ratio": 9} for _ in range(3)]
    (fig4, _) = paper_claims(outcomes, iterations, 1000)
    assert fig4.first == 992.0
    # the same on every seed: no spread, and above 0
    assert (fig4.interval.low, fig4.interval.high) == (992.0, 992.0)
    assert fig4.verdict == "settled: design 2 is faster"


def test_one_seed_settles_nothing() -> None:
    claims = paper_claims([outcome(0, {"stream": 1.5})], [{"design1": 9, "design2": 8}], 10)
    assert {c.verdict for c in claims} == {"not settled: 1 seed settles nothing"}


def test_failed_missions_are_left_out() -> None:
    outcomes = [
        outcome(0, {"stream": 1.5}),
        Outcome(1, 0.0, error="boom"),
        outcome(2, {"stream": 1.7}),
    ]
    claims = paper_claims(outcomes, [{"design1": 9, "design2": 8}] * 3, 10)
    stream = next(c for c in claims if c.claim.startswith("stream:"))
    assert stream.interval.n == 2
