"""The paper's claims over several seeds (`coopsense reproduce --seeds N`), each with its 95%
interval and whether the seeds settle it.

A claim is a quantity measured on every seed's mission (paired within the seed where it
compares two filters: both ran on the same mission), its mean and interval over the seeds
(`cli.sweep.stats`), and a verdict: settled one way if the whole interval is on one side of
the claim's bar, else not settled by that many seeds. Sans-IO: outcomes in, claims out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from coopsense.cli.reports.summary import CENTRALIZED
from coopsense.cli.sweep.mission import Outcome
from coopsense.cli.sweep.stats import Interval, mean_interval, settles

# the per-tick filters, each with a weighted update and a normal average
PER_TICK = ("design1", "design2", "ratio")
RATIO = "rmse_ratio"  # a map's per-sensor mean RMSE over the centre's, on the same mission


@dataclass(frozen=True)
class Claim:
    """One claim: what it says, what is measured on each seed and its values (the first the
    figures' seed's), the interval over the seeds and the verdict."""

    claim: str
    measure: str
    values: tuple[float | None, ...]  # per seed whose mission finished, the first first
    interval: Interval
    verdict: str

    @property
    def first(self) -> float | None:
        return self.values[0] if self.values else None

    def as_json(self) -> dict[str, Any]:
        i = self.interval
        return {
            "claim": self.claim,
            "measure": self.measure,
            "first_seed": self.first,
            "values": list(self.values),
            "seeds": i.n,
            "mean": i.mean,
            "ci95_low": i.low,
            "ci95_high": i.high,
            "verdict": self.verdict,
        }


def _claim(
    claim: str, measure: str, values: Sequence[float | None], sides: tuple[str, str], bar: float
) -> Claim:
    """`sides`: what it means that the interval is above `bar`, and below it."""
    interval = mean_interval(values)
    side = settles(interval, bar)
    if interval.n < 2:
        verdict = f"not settled: {interval.n} seed settles nothing"
    elif side == 0:
        verdict = f"not settled by {interval.n} seeds"
    else:
        verdict = f"settled: {sides[0] if side > 0 else sides[1]}"
    return Claim(claim, measure, tuple(values), interval, verdict)


def paper_claims(
    outcomes: Sequence[Outcome],
    iterations: Sequence[Mapping[str, int | None]],
    max_iterations: int,
) -> list[Claim]:
    """The claims over the seeds whose missions finished (`outcomes`, the first the figures'
    seed) and over every seed's fig 4 (`iterations`: each filter's iterations to converge,
    None past `max_iterations`, which is then counted as that many)."""
    claims = []
    waited = [{f: max_iterations if n is None else n for f, n in it.items()} for it in iterations]
    claims.append(
        _claim(
            "design 2 converges faster than design 1 (fig 4)",
            "iterations to converge, design 1 minus design 2",
            [float(it["design1"] - it["design2"]) for it in waited],
            ("design 2 is faster", "design 1 is faster, against the paper"),
            0.0,
        )
    )
    ok = [o for o in outcomes if o.error is None]
    for f in PER_TICK:
        weighted, normal = f"{f}-weighted", f"{f}-normal"
        if not all(weighted in o.maps and normal in o.maps for o in ok) or not ok:
            continue
        claims.append(
            _claim(
                f"{f}: the weighted update (eqs 28-30) against the normal average",
                f"RMSE/C of {weighted} minus {normal}",
                [_less(o.maps[weighted][RATIO], o.maps[normal][RATIO]) for o in ok],
                ("the normal average is better", "the weighted update is better"),
                0.0,
            )
        )
    names = [name for name in (ok[0].maps if ok else ()) if name != CENTRALIZED]
    claims.extend(
        _claim(
            f"{name}: its RMSE against the centre's",
            f"RMSE/C of {name}",
            [o.maps[name][RATIO] for o in ok],
            ("worse than the centre's", "better than the centre's"),
            1.0,
        )
        for name in names
    )
    return claims


def _less(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b
