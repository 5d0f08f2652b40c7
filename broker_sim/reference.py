"""The reference simulation: the whole swarm as one batch of rows, with an in-memory radio.

Each tick does what the emulator does, with the same code (`agents.sensor_rows`), in the same
order:
1. the leader's state from the coverage path; every sensor's readings (eqs 3-5);
2. the beacon round: every sensor is heard by those within r whose delivery is not lost;
3. the flocking control from what was heard (eq 40);
4. L consensus rounds of the filters that run (scenario.consensus.maps: the streaming filter,
   CF1/CF2 under both designs, the per-tick ratio filter), each round's frames subject to loss;
5. temporal fusion of every per-tick filter (eqs 28-30, and the normal average);
6. the world integrates (eq 31).
Kills and restarts (`faults`, each at a tick) do what they do in a lockstep mission (DESIGN.md
§7.1, §7.2): a sensor killed at T has done T - 1; from T it reads, hears and says nothing, its
body stopped where it was, its row reset, and every sensor undoes it as it begins T
(`StreamRows.undo`); restarted at T2, it takes back, before T2, its last checkpoint (taken as it
completed a tick every `emulator.checkpoint_every`) and goes on from rest where it stopped.
The fusion centre folds in every reading (not through the radio). Loss is off unless
`with_loss`: then the scenario's loss model decides each delivery from (seed, tick, round,
link). The radio here is the emulator's rule without the transport: a frame reaches every
other sensor within r of its sender's true position, unless its receiver's channel has no room
for it (`broker_sim.channel`, when the scenario bounds it; always, as range is) or its delivery
is lost.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.agents.sensor_rows import Readings, Saved, SensorRows, checkpoint_due
from coopsense.broker_sim import metrics
from coopsense.broker_sim.centralized import CentralizedFusion
from coopsense.broker_sim.channel import carried, phase_bytes
from coopsense.broker_sim.dynamics import initial_state, integrate
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.heap import retain_freed_memory
from coopsense.broker_sim.loss import LossModel
from coopsense.broker_sim.sensing import Sensing
from coopsense.protocol.frame_batch import write_frames
from coopsense.protocol.frame_table import FrameTable
from coopsense.protocol.messages import Fault
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass
class TickMetrics:
    """Per-tick metrics (DESIGN.md §3.9), one row per recorded tick."""

    tick: list[int] = field(default_factory=list)
    rmse: dict[str, list[FloatArray]] = field(default_factory=dict)  # by map
    stream_mass_error: list[float] = field(default_factory=list)
    stranded_fraction: list[float] = field(default_factory=list)
    centralized_rmse: list[float] = field(default_factory=list)
    coverage: list[float] = field(default_factory=list)
    largest_component: list[float] = field(default_factory=list)
    algebraic_connectivity: list[float] = field(default_factory=list)
    min_distance: list[float] = field(default_factory=list)
    tracking_error: list[float] = field(default_factory=list)
    lattice_energy: list[float] = field(default_factory=list)


@dataclass
class ReferenceResult:
    """What a reference mission returns. Maps are (n, C); NaN where a sensor knows nothing."""

    scenario: Scenario
    ticks: int
    truth: FloatArray
    centralized: FloatArray
    centralized_confidence: FloatArray
    observed: NDArray[np.bool_]
    maps: dict[str, FloatArray]
    confidence: dict[str, FloatArray]
    metrics: TickMetrics
    trajectory: FloatArray
    leader: FloatArray
    frames_sent: int = 0
    frames_lost: int = 0
    frames_lost_to_channel: int = 0
    frames_cut: int = 0  # the stream filter's frames cut to `consensus.frame_bytes`
    frames_over_budget: int = 0  # ... and those over it, by what a frame cannot cut
    largest_frame_bytes: int = 0  # the stream part of the largest round frame
    stream_bytes: int = 0  # ... and of all of them


class ReferenceSimulation:
    """Steps a mission tick by tick; `run()` does the whole of it. `filters` are the filters
    that run (None: the scenario's `consensus.maps`); `faults`: kills and restarts, each with
    its `at_tick` (ValueError for another fault, or one without a tick)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        with_loss: bool = False,
        filters: Sequence[str] | None = None,
        faults: Sequence[Fault] = (),
    ) -> None:
        retain_freed_memory()  # each round's temporaries reuse the last round's pages
        self.scenario = scenario
        self.n = scenario.sensors.count
        self.sensing = Sensing(scenario)
        self.path = CoveragePath(scenario)
        self.loss = LossModel(scenario.radio.loss, scenario.seed, scenario.sensors.comm_range)
        self.with_loss = with_loss
        self.phase_bytes = phase_bytes(scenario)
        self.quiet_from = mission_ticks(scenario) - scenario.consensus.quiet_ticks
        self.q, self.p = initial_state(scenario)
        self.centre = CentralizedFusion(scenario.grid.n_cells)
        self.all = np.arange(self.n, dtype=np.int64)
        chosen = None if filters is None else tuple(filters)
        self.rows = SensorRows(scenario, self.all, filters=chosen)
        self.stream = self.rows.stream
        self.map_names = self.rows.map_names
        self.tick = 0
        self.frames_sent = 0
        self.frames_lost = 0
        self.frames_lost_to_channel = 0
        for i in range(self.n):
            self.rows.start(i, 0)
        for f in faults:
            if f.kind not in ("kill", "restart") or f.at_tick is None:
                raise ValueError(
                    f"the reference takes kills and restarts at a tick, not {f.kind} at {f.at_tick}"
                )
        self.faults = sorted(faults, key=lambda f: f.at_tick or 0)
        self.live = np.ones(self.n, dtype=bool)
        self.saved: dict[int, tuple[int, Saved]] = {}  # sensor -> its last checkpoint

    def _heard(
        self,
        tick: int,
        round_: int,
        links: tuple[IntArray, IntArray, FloatArray],
        frames: FrameTable,
        live: IntArray,
    ) -> tuple[IntArray, IntArray]:
        """The deliveries of a (tick, round) over the links in range (src, dst, dist; sorted by
        dst, then src) of `frames`: (receiver, sender) of each frame its receiver's channel
        carried and the loss model did not drop, sorted by receiver, then sender, each frame
        named by its row in `frames` (the sensors in the mission, `live`, in id order). As the
        radio's (`RadioModel.deliver`): the loss model draws for every link in range."""
        src, dst, dist = links
        self.frames_sent += len(src)
        ok = np.ones(len(src), dtype=bool)
        if self.phase_bytes is not None:
            size = np.zeros(self.n, dtype=np.int64)
            size[frames.sender] = write_frames(frames)[1]
            ok = carried(self.scenario.seed, tick, round_, (src, dst), size[src], self.phase_bytes)
            self.frames_lost_to_channel += int((~ok).sum())
        if self.with_loss:
            delivered = self.loss.delivered(tick, round_, src, dst, dist)
            self.frames_lost += int((ok & ~delivered).sum())
            ok &= delivered
        return dst[ok], np.searchsorted(live, src[ok]).astype(np.int64)

    def step(self) -> None:
        """One tick of the mission (see the module docstring for its order)."""
        sc, t, rows = self.scenario, self.tick, self.rows
        self._faults_due(t)
        live = self.all[self.live]
        readings = self.sensing.read(self.q[live], t, live, sensing=t < self.quiet_from)
        self.centre.add(readings.cell, readings.value, readings.variance)
        at = np.searchsorted(readings.sensor, np.append(live, self.n)).astype(np.int64)
        mine = Readings(at, readings.cell, readings.value, readings.variance)
        beacons = rows.begin(live, t, self.q[live], self.p[live], mine)
        # who is in range of whom: the same for all the tick's rounds (sorted by dst, src)
        src, dst = (live[e] for e in directed_edges(self.q[live], sc.sensors.comm_range))
        dist = np.linalg.norm(self.q[src] - self.q[dst], axis=1)
        links = (src, dst, dist)
        u, frames = rows.after_beacons(live, beacons, *self._heard(t, 0, links, beacons, live))
        for round_ in range(1, sc.consensus.iterations + 1):
            heard = self._heard(t, round_, links, frames, live)
            got = rows.after_round(live, frames, *heard)
            if got is not None:
                frames = got
        self._checkpoint_due(live, t)
        control = np.zeros_like(self.q)
        control[live] = u
        self.p[~self.live] = 0.0  # crash-stopped: q + 0 dt + 0 dt^2 / 2 is q, exactly
        self.q, self.p = integrate(self.q, self.p, control, sc.dt)
        self.tick += 1

    def _faults_due(self, t: int) -> None:
        """The kills and restarts at tick t, in the order given: a killed sensor's row starts
        afresh and every sensor in the mission undoes it; a restarted one takes its last
        checkpoint back."""
        for f in [f for f in self.faults if f.at_tick == t]:
            for j in f.sensors:
                if f.kind == "kill" and self.live[j]:
                    self.live[j] = False
                    self.rows.reset(j)
                    self.rows.neighbour_gone_all(np.array([j], dtype=np.int64))
                    for i in self.all[self.live].tolist():
                        self.rows.undo(i, j)
                elif f.kind == "restart" and not self.live[j]:
                    self.live[j] = True
                    if j in self.saved:
                        self.rows.take_saved(j, self.saved[j][1])
                    self.saved.pop(j, None)  # its next incarnation checkpoints anew
                    self.rows.start(j, t)

    def _checkpoint_due(self, live: IntArray, t: int) -> None:
        """Each sensor's checkpoint as it completes a tick every `checkpoint_every`, as a
        node takes it (`SensorNodes`)."""
        every = self.scenario.emulator.checkpoint_every
        for i in live.tolist():
            last = self.saved[i][0] if i in self.saved else -1
            if checkpoint_due(t, last, every):
                self.saved[i] = (t, self.rows.saved(i))

    def maps(self) -> dict[str, FloatArray]:
        return {v: est for v, (est, _) in self.rows.maps_of(self.all).items()}

    def confidences(self) -> dict[str, FloatArray]:
        return {v: conf for v, (_, conf) in self.rows.maps_of(self.all).items()}

    def record(self, rec: TickMetrics, q_before: FloatArray) -> None:
        c = self.scenario.grid.n_cells
        observed = self.centre.observed
        truth = self.sensing.truth[observed]
        rec.tick.append(self.tick - 1)
        for f, tf in self.rows.fusion.items():
            for update, (num, den) in (
                ("weighted", (tf.weighted_num, tf.weighted_den)),
                ("normal", (tf.normal_sum, tf.normal_count)),
            ):
                n_o = num.reshape(-1, c)[:, observed]
                d_o = den.reshape(-1, c)[:, observed]
                est = np.divide(n_o, d_o, out=np.zeros_like(n_o), where=d_o > 0)
                rmse = np.sqrt(np.mean((est - truth) ** 2, axis=1))
                rec.rmse.setdefault(f"{f}-{update}", []).append(rmse)
        if self.stream is not None:
            est, _ = self.stream.estimate()
            est = np.where(np.isnan(est[:, observed]), 0.0, est[:, observed])
            rec.rmse.setdefault(STREAM, []).append(np.sqrt(np.mean((est - truth) ** 2, axis=1)))
            error, stranded = self.stream.swarm_books()
            rec.stream_mass_error.append(error)
            rec.stranded_fraction.append(stranded)
        rec.centralized_rmse.append(
            float(metrics.map_rmse(self.centre.estimate(), self.sensing.truth, observed))
        )
        rec.coverage.append(metrics.coverage(observed))
        q_t, _ = self.path.leader(self.tick - 1)
        sc = self.scenario
        shape = metrics.formation(q_before, q_t, sc.sensors.comm_range, sc.lattice_distance)
        rec.largest_component.append(shape.largest_component)
        rec.algebraic_connectivity.append(shape.algebraic_connectivity)
        rec.min_distance.append(shape.min_distance)
        rec.tracking_error.append(shape.tracking_error)
        rec.lattice_energy.append(shape.lattice_energy)

    def run(
        self,
        ticks: int | None = None,
        *,
        metrics_every: int = 1,
        progress: Callable[[int, int], None] | None = None,
    ) -> ReferenceResult:
        total = mission_ticks(self.scenario) if ticks is None else ticks
        rec = TickMetrics()
        traj = np.zeros((total + 1, self.n, self.scenario.sensors.dims))
        leader = np.zeros((total, self.scenario.sensors.dims))
        traj[0] = self.q
        for k in range(total):
            q_before = self.q
            leader[k] = self.path.leader(self.tick)[0]
            self.step()
            traj[k + 1] = self.q
            if metrics_every > 0 and (k % metrics_every == 0 or k == total - 1):
                self.record(rec, q_before)
            if progress is not None:
                progress(k + 1, total)
        return ReferenceResult(
            scenario=self.scenario,
            ticks=total,
            truth=self.sensing.truth,
            centralized=self.centre.estimate(),
            centralized_confidence=self.centre.information.copy(),
            observed=self.centre.observed.copy(),
            maps=self.maps(),
            confidence=self.confidences(),
            metrics=rec,
            trajectory=traj,
            leader=leader,
            frames_sent=self.frames_sent,
            frames_lost=self.frames_lost,
            frames_lost_to_channel=self.frames_lost_to_channel,
            **self._budget_counts(),
        )

    def _budget_counts(self) -> dict[str, int]:
        s = self.stream
        if s is None:
            return {}
        return {
            "frames_cut": int(s.counts["cut"].sum()),
            "frames_over_budget": int(s.counts["over_budget"].sum()),
            "largest_frame_bytes": int(s.largest.max(initial=0)),
            "stream_bytes": int(s.bytes_out.sum()),
        }


def run_reference(
    scenario: Scenario,
    *,
    with_loss: bool = False,
    filters: Sequence[str] | None = None,
    ticks: int | None = None,
    metrics_every: int = 1,
    progress: Callable[[int, int], None] | None = None,
    faults: Sequence[Fault] = (),
) -> ReferenceResult:
    """Run a whole mission in the reference simulation (`filters`, `faults`: see
    ReferenceSimulation)."""
    sim = ReferenceSimulation(scenario, with_loss=with_loss, filters=filters, faults=faults)
    return sim.run(ticks, metrics_every=metrics_every, progress=progress)
