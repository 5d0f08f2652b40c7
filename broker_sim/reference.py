"""The reference simulation: the whole swarm, synchronous and vectorised, as the oracle.

Each tick does what the emulator does, in the same order and with the same functions:
1. the leader's state from the coverage path; every sensor's readings (eqs 3-5);
2. the beacon round: every sensor is heard by those within r whose delivery is not lost;
3. the flocking control from what was heard (eq 40);
4. L consensus rounds of the filters that run (scenario.consensus.maps: the streaming filter,
   CF1/CF2 under both designs, the per-tick ratio filter), each round's frames subject to loss;
5. temporal fusion of every per-tick filter (eqs 28-30, and the normal average);
6. the world integrates (eq 31).
The fusion centre folds in every reading (not through the radio). Loss is off unless
`with_loss`: then the scenario's loss model decides each delivery from (seed, tick, round, link).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.cellgraph import CellGraph, build_cell_graph
from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.agents.filter_loader import load_filters
from coopsense.agents.filters import PaperConsensus, RatioConsensus
from coopsense.agents.flocking import FlockingParams, flocking_control
from coopsense.agents.fusion import STREAM, TemporalFusion, scenario_maps
from coopsense.broker_sim import metrics
from coopsense.broker_sim.centralized import CentralizedFusion
from coopsense.broker_sim.dynamics import initial_state, integrate
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.heap import retain_freed_memory
from coopsense.broker_sim.loss import LossModel
from coopsense.broker_sim.sensing import Readings, Sensing
from coopsense.broker_sim.stream_reference import RunningSumSwarm
from coopsense.broker_sim.swarm_links import SwarmLinks
from coopsense.broker_sim.user_reference import UserFilterSwarm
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


@dataclass
class _Link:
    src: IntArray
    dst: IntArray
    dist: FloatArray


class ReferenceSimulation:
    """Steps a mission tick by tick; `run()` does the whole of it. `filters` are the filters
    that run (None: the scenario's `consensus.maps`)."""

    def __init__(
        self, scenario: Scenario, *, with_loss: bool = False, filters: Sequence[str] | None = None
    ) -> None:
        retain_freed_memory()  # each round's temporaries reuse the last round's pages
        self.scenario = scenario
        self.n = scenario.sensors.count
        self.sensing = Sensing(scenario)
        self.path = CoveragePath(scenario)
        self.params = FlockingParams.from_scenario(scenario)
        self.loss = LossModel(scenario.radio.loss, scenario.seed, scenario.sensors.comm_range)
        self.with_loss = with_loss
        self.quiet_from = mission_ticks(scenario) - scenario.consensus.quiet_ticks
        self.q, self.p = initial_state(scenario)
        c = scenario.grid.n_cells
        self.centre = CentralizedFusion(c)
        chosen = scenario.consensus.maps if filters is None else tuple(filters)
        self.map_names = scenario_maps(scenario.consensus, chosen)
        self.paper = "design1" in chosen or "design2" in chosen
        self.ratio = "ratio" in chosen
        per_tick = [f for f in ("design1", "design2") if self.paper] + ["ratio"] * self.ratio
        self.fusion = {f: TemporalFusion(self.n * c) for f in per_tick}
        self.stream = RunningSumSwarm(self.n, c, scenario) if STREAM in chosen else None
        # the user filters, per sensor in Python as a node runs them
        self.users = [
            UserFilterSwarm(f, scenario, name)
            for f, name in zip(load_filters(scenario), scenario.consensus.user_maps, strict=True)
        ]
        # whom each sensor sends to: the streaming filter's links, and a LINKS user filter's
        self.users_told_links = any(u.wants_links for u in self.users)
        wants_links = self.stream is not None or self.users_told_links
        self.links = SwarmLinks(self.n, scenario) if wants_links else None
        self.tick = 0
        self.frames_sent = 0
        self.frames_lost = 0

    def _heard(self, tick: int, round_: int, links: _Link) -> NDArray[np.bool_] | None:
        self.frames_sent += len(links.src)
        if not self.with_loss:
            return None
        ok = self.loss.delivered(tick, round_, links.src, links.dst, links.dist)
        self.frames_lost += int((~ok).sum())
        return ok

    def step(self) -> None:
        """One tick of the mission (see the module docstring for its order)."""
        sc, t, c = self.scenario, self.tick, self.scenario.grid.n_cells
        q_t, p_t = self.path.leader(t)
        readings = self.sensing.read(self.q, t, sensing=t < self.quiet_from)
        self.centre.add(readings.cell, readings.value, readings.variance)
        if self.stream is not None:
            self.stream.inject(readings.sensor, readings.cell, readings.value, readings.variance)
        src, dst = directed_edges(self.q, sc.sensors.comm_range)
        geo = _Link(src, dst, np.linalg.norm(self.q[src] - self.q[dst], axis=1))
        heard = self._heard(t, 0, geo)
        heard_index = np.flatnonzero(heard) if heard is not None else np.arange(len(src))
        links = geo if heard is None else _Link(src[heard], dst[heard], geo.dist[heard])
        u = flocking_control(self.q, self.p, links.src, links.dst, q_t, p_t, self.params)
        chosen = self._begin_links(t, readings, links, geo)
        paper = self._paper_filters(readings, links) if self.paper else None
        ratio = self._ratio_filter(readings, links) if self.ratio else None
        for round_ in range(1, sc.consensus.iterations + 1):
            # every sensor transmits to all in range; only links heard at the beacon count
            ok_geo = self._heard(t, round_, geo)
            ok = None if ok_geo is None else ok_geo[heard_index]
            if self.stream is not None and chosen is not None:
                self.stream.round_on_radio(t, chosen, ok_geo, geo.src, geo.dst, round_)
            if paper is not None:
                graph, cf = paper
                kept_e = graph.src if ok is None else graph.src[ok[graph.link]]
                cf.step(
                    None if ok is None else ok[graph.link], cf.state[kept_e], graph.degree[kept_e]
                )
            if ratio is not None:
                rc, _, degree = ratio
                kept_l = links.src if ok is None else links.src[ok]
                rc.step(ok, rc.state[kept_l], degree[kept_l])
            for user in self.users:
                user.round(t, round_, ok, ok_geo, geo.src, geo.dst)
            if chosen is not None:
                chosen.after_round(t, ok_geo, geo.src, geo.dst)

        flat = readings.sensor * c + readings.cell
        if paper is not None:
            (e1, w1), (e2, w2) = paper[1].results()
            self.fusion["design1"].update(flat, e1, w1)
            self.fusion["design2"].update(flat, e2, w2)
        if ratio is not None:
            rc, active, _ = ratio
            e_r, w_r = rc.results()
            has = w_r > 0
            rows, cols = np.nonzero(has)
            self.fusion["ratio"].update(rows * c + active[cols], e_r[has], w_r[has])
        for user in self.users:
            user.end_tick(t)

        self.q, self.p = integrate(self.q, self.p, u, sc.dt)
        self.tick += 1

    def _begin_links(
        self, t: int, readings: Readings, links: _Link, geo: _Link
    ) -> SwarmLinks | None:
        """After the beacon round: choose every D_j (if a filter sends on links), relink the
        streaming filter and begin the user filters' tick; returns the links chosen."""
        chosen = self.links
        if chosen is not None:
            chosen.begin_tick(t, self.q, self.p, links.src, links.dst, geo.src, geo.dst)
            if self.stream is not None:
                self.stream.begin_tick(chosen)
        told = chosen is not None and self.users_told_links
        receivers = chosen.receivers() if told and chosen is not None else None
        for user in self.users:
            user.begin_tick(t, readings, links.src, links.dst, receivers)
        return chosen

    def _paper_filters(self, readings: Readings, links: _Link) -> tuple[CellGraph, PaperConsensus]:
        """CF1/CF2 under both designs over the observation entries (one tick)."""
        sc = self.scenario
        graph = build_cell_graph(links.src, links.dst, readings.sensor, readings.cell)
        paper = PaperConsensus(
            readings.value,
            readings.variance,
            graph.degree,
            graph.dst,
            readings.variance[graph.src],
            sc.c1w,
            sc.c2w,
        )
        return graph, paper

    def _ratio_filter(
        self, readings: Readings, links: _Link
    ) -> tuple[RatioConsensus, IntArray, FloatArray]:
        """The per-tick ratio filter over (sensor, active cell), every sensor relaying."""
        active, col = np.unique(readings.cell, return_inverse=True)
        mass = np.zeros((self.n, len(active), 2))
        mass[readings.sensor, col] = RatioConsensus.mass(readings.value, readings.variance)
        radio_degree = np.bincount(links.dst, minlength=self.n).astype(np.float64)
        return RatioConsensus(mass, links.dst, radio_degree), active, radio_degree

    def maps(self) -> dict[str, FloatArray]:
        shape = (self.n, self.scenario.grid.n_cells)
        out = {} if self.stream is None else {STREAM: self.stream.estimate()[0]}
        for f, tf in self.fusion.items():
            out[f"{f}-weighted"] = tf.weighted().reshape(shape)
            out[f"{f}-normal"] = tf.normal().reshape(shape)
        for name, user in zip(self.scenario.consensus.user_maps, self.users, strict=True):
            out[name] = user.estimate()[0]
        return {v: out[v] for v in self.map_names}

    def confidences(self) -> dict[str, FloatArray]:
        shape = (self.n, self.scenario.grid.n_cells)
        out = {} if self.stream is None else {STREAM: self.stream.estimate()[1]}
        for f, tf in self.fusion.items():
            out[f"{f}-weighted"] = tf.confidence().reshape(shape)
            out[f"{f}-normal"] = tf.normal_count.reshape(shape).copy()
        for name, user in zip(self.scenario.consensus.user_maps, self.users, strict=True):
            out[name] = user.estimate()[1]
        return {v: out[v] for v in self.map_names}

    def record(self, rec: TickMetrics, q_before: FloatArray) -> None:
        c = self.scenario.grid.n_cells
        observed = self.centre.observed
        truth = self.sensing.truth[observed]
        rec.tick.append(self.tick - 1)
        for f, tf in self.fusion.items():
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
            rec.stream_mass_error.append(self.stream.mass_error())
            rec.stranded_fraction.append(self.stream.stranded_fraction())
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
        )


def run_reference(
    scenario: Scenario,
    *,
    with_loss: bool = False,
    filters: Sequence[str] | None = None,
    ticks: int | None = None,
    metrics_every: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> ReferenceResult:
    """Run a whole mission in the reference simulation (`filters`: see ReferenceSimulation)."""
    sim = ReferenceSimulation(scenario, with_loss=with_loss, filters=filters)
    return sim.run(ticks, metrics_every=metrics_every, progress=progress)
