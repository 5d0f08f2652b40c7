"""What `coopsense run` says of the user filters: their failures, and in lockstep how far the
emulator's maps are from the reference's (the same filter run per sensor in the reference)."""

from __future__ import annotations

from typing import Any

from coopsense.agents.filter_loader import load_filters
from coopsense.agents.user_filter import FAILURES
from coopsense.broker_sim import metrics
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.orchestrate import EmulatorResult


def user_filter_report(result: EmulatorResult) -> dict[str, Any]:
    """Per user filter (by map name): its spec, its failures summed over the sensors, and
    `reference_max_difference`, max |reference - emulator| over every sensor and cell (NaN
    counting as 0), for a DETERMINISTIC filter in a lockstep mission without faults (else
    None: the two need not agree)."""
    sc = result.scenario
    if not sc.consensus.user_filters:
        return {}
    classes = load_filters(sc)
    comparable = sc.emulator.timing == "lockstep" and not result.faults
    wanted = comparable and any(cls.DETERMINISTIC for cls in classes)
    # only the user filters: the flock and the radio's decisions are all they need
    reference = run_reference(sc, with_loss=True, filters=(), metrics_every=0) if wanted else None
    out: dict[str, Any] = {}
    for spec, name, cls in zip(
        sc.consensus.user_filters, sc.consensus.user_maps, classes, strict=True
    ):
        diff = None
        if reference is not None and cls.DETERMINISTIC:
            diff = metrics.max_difference(reference.maps[name], result.maps[name])
        out[name] = {
            "spec": spec,
            "failures": {kind: result.counted(f"{kind}/{name}") for kind in FAILURES},
            "reference_max_difference": diff,
        }
    return out
