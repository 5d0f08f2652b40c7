"""`coopsense reproduce --seeds N`: the paper mission on N seeds, for the claims' intervals.

The first seed is the scenario's, whose mission `reproduce` ran already for its figures: its
result is measured as it is, and the other N - 1 seeds run in worker processes on this
machine's cores (`cli.sweep.local`), as `reproduce` runs its mission: every filter, the
radio losing nothing (the reference's default). Fig 4's demo is cheap and runs here, per seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from coopsense.broker_sim.consensus_demo import (
    FIG4_MAX_ITERATIONS,
    ConsensusDemo,
    consensus_demo,
)
from coopsense.broker_sim.reference import ReferenceResult
from coopsense.cli.sweep.claims import paper_claims
from coopsense.cli.sweep.grid import Plan, label, plan_missions, seed_range
from coopsense.cli.sweep.local import LocalPool
from coopsense.cli.sweep.mission import Outcome, measure
from coopsense.protocol.scenario import FILTERS, Scenario


def seeds_plan(scenario: Scenario, count: int) -> Plan:
    """The N seeds' plan (SweepError naming --seeds if they pass the largest seed)."""
    return Plan(
        scenario=scenario,
        seeds=seed_range(scenario.seed, count),
        filters=FILTERS,
        with_loss=False,
    )


def seeded_claims(
    plan: Plan,
    first: tuple[ReferenceResult, float, ConsensusDemo],
    workers: int,
    progress: Callable[[int, int], None],
) -> dict[str, Any]:
    """The claims over `plan`'s seeds (`first`: the first seed's result, its seconds and its
    fig 4, already run), with the seeds and any mission that failed, as JSON values."""
    missions = plan_missions(plan)
    result, seconds, demo = first
    outcomes: dict[int, Outcome] = {0: measure(missions[0], result, seconds)}
    progress(1, len(missions))
    if len(missions) > 1:
        runs = LocalPool(workers)(missions[1:])
        try:
            for outcome in runs:
                outcomes[outcome.mission] = outcome
                progress(len(outcomes), len(missions))
        finally:
            runs.close()
    done = [outcomes[m.index] for m in missions]
    iterations = [demo.iterations, *(consensus_demo(m.scenario).iterations for m in missions[1:])]
    claims = paper_claims(done, iterations, FIG4_MAX_ITERATIONS)
    return {
        "seeds": list(plan.seeds),
        "fig4_max_iterations": FIG4_MAX_ITERATIONS,
        "claims": [c.as_json() for c in claims],
        "failed": [
            {"mission": label(missions[o.mission]), "error": o.error}
            for o in done
            if o.error is not None
        ],
    }
