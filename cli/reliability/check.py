"""A check's verdict: what was injected, what was measured, and whether it passed: a row of
docs/RELIABILITY.md (cli/reliability/checks.py writes them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

RMSE_BOUND = 1.25  # the map bound of the kill rows: a map at most this times its reference's


@dataclass
class Check:
    """One scenario's verdict: what was injected, what was measured, and whether it passed."""

    name: str
    injected: str
    criterion: str
    measured: dict[str, Any] = field(default_factory=dict)
    happened: bool = False  # the fault demonstrably took place
    held: bool = False  # the criterion held

    @property
    def passed(self) -> bool:
        """Only a fault that demonstrably happened, and a criterion that held."""
        return self.happened and self.held
