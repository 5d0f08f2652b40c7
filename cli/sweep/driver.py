"""A sweep from its plan to its journal: which missions to run, running them, keeping each.

`run_sweep` runs a plan's missions through an executor (this machine's worker processes,
`cli.sweep.local`, or a Dask cluster, `cli.sweep.cluster`), writing each outcome to the
folder's journal as it comes. Interrupted (KeyboardInterrupt: Ctrl-C, or SIGTERM as the
command maps it), it ends the executor and returns what finished; with `resume` it runs only
the missions the journal does not hold finished (a failed one is run again).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from coopsense.cli.sweep.grid import Mission, Plan, SweepError, plan_missions
from coopsense.cli.sweep.mission import Outcome
from coopsense.cli.sweep.store import PLAN, SweepFolder

Executor = Callable[[Sequence[Mission]], Generator[Outcome, None, None]]
Progress = Callable[[int, int], None]


@dataclass
class SweepRun:
    """A sweep's missions and the outcomes its folder holds, after a run."""

    plan: Plan
    missions: list[Mission]
    outcomes: dict[int, Outcome] = field(default_factory=dict)
    ran: int = 0  # missions run this time
    interrupted: bool = False

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes.values() if o.error is not None]

    @property
    def left(self) -> int:
        """Missions not finished (a failed one counts as finished: it is a row)."""
        return len(self.missions) - len(self.outcomes)


def run_sweep(
    plan: Plan,
    folder: Path,
    executor: Executor,
    *,
    resume: bool = False,
    progress: Progress | None = None,
) -> SweepRun:
    """Run `plan` into `folder` (which must hold no other sweep; with `resume`, this one)."""
    missions = plan_missions(plan)
    folder.mkdir(parents=True, exist_ok=True)
    store = SweepFolder(folder)
    check_folder(store, plan, resume=resume)
    store.write_plan(plan.as_json())
    run = SweepRun(plan, missions, store.outcomes() if resume else {})
    todo = [m for m in missions if m.index not in run.outcomes or run.outcomes[m.index].error]
    kept = len(missions) - len(todo)
    tell = progress or (lambda _done, _total: None)
    tell(kept, len(missions))
    outcomes = executor(todo)
    try:
        for outcome in outcomes:
            store.append(outcome)
            run.outcomes[outcome.mission] = outcome
            run.ran += 1
            tell(kept + run.ran, len(missions))
    except KeyboardInterrupt:
        run.interrupted = True
    finally:
        outcomes.close()
    if run.interrupted:  # what is on disk, if Ctrl-C came as a line was being written
        run.outcomes = store.outcomes()
    return run


def check_folder(store: SweepFolder, plan: Plan, *, resume: bool) -> None:
    """Refuse a folder that holds another sweep, or (resuming) none or a different one."""
    stored = store.plan()
    where = store.path / PLAN
    if stored is None and resume:
        raise SweepError(f"--resume: {store.path} holds no sweep ({where} is missing)")
    if stored is not None and not resume:
        done = len(store.outcomes())
        raise SweepError(
            f"--out {store.path} holds a sweep already ({done} missions finished): "
            "--resume runs the rest of it, or choose another --out"
        )
    if stored is not None:
        differs = [key for key, value in plan.as_json().items() if stored.get(key) != value]
        if differs:
            raise SweepError(
                f"--resume: {store.path} holds another sweep (its {', '.join(differs)} "
                "differ): resume it with no --set, --seeds, --scenario or --maps, or choose "
                "another --out"
            )
