"""The claims of `reproduce --seeds` in summary.md: enough digits to tell an interval's ends
apart."""

from __future__ import annotations

from typing import Any

from coopsense.cli.reports.claims import claims_markdown


def claims(low: float | None, high: float | None) -> dict[str, Any]:
    claim = {
        "claim": "stream: its RMSE against the centre's",
        "measure": "RMSE/C of stream",
        "first_seed": 1.0000031,
        "seeds": 5,
        "mean": 1.0000036,
        "ci95_low": low,
        "ci95_high": high,
        "verdict": "settled: worse than the centre's",
    }
    return {"seeds": [0, 1, 2, 3, 4], "fig4_max_iterations": 9, "claims": [claim], "failed": []}


def test_an_interval_near_one_gets_the_digits_that_tell_its_ends_apart() -> None:
    md = claims_markdown(claims(1.0000012, 1.0000058))
    assert "| 1.000003 | 1.000004 | [1.000001, 1.000006] | settled: worse than the centre's |" in md
    assert md.startswith("## The claims over 5 seeds (0-4)")


def test_no_interval_is_said() -> None:
    md = claims_markdown(claims(None, None))
    assert "| 1 | 1 | n/a |" in md
