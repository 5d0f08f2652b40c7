"""A plain oracle of what a sensor computes, written from docs/DESIGN.md, not from the kernels.

One sensor at a time, dense arrays and loops, every frame carrying everything: the streaming
filter (§3.4-§3.7), whom a sensor sends to (§3.6), the paper's CF1/CF2 under both designs
with their temporal fusion (§2.6-§2.8), the per-tick ratio filter (§3.3) and the flocking
control (§2.4). Nothing here calls the code under test: the batch kernels
(`agents.sensor_rows` and what it calls) answer to this.

The streaming filter's arithmetic is laid down in DESIGN.md operation by operation (a share
is mass / (1 + |D|); a receiver adds its senders' sigma - rho one after another from 0, in
id order, then mass + that), so it must agree to the last bit. The other filters' formulas
are the paper's equations; their sums are taken in loops here and in numpy there, so they
agree to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Floats = NDArray[np.float64]
NEVER = -(2**62)
ACK_TICKS = 5  # DESIGN.md §3.5: what a sensor took, or took back, is said for a while


def seq_of(tick: int, round_: int) -> int:
    """A frame's sequence number (DESIGN.md §3.5): tick * 1024 + round."""
    return tick * 1024 + round_


# -- the streaming filter -------------------------------------------------------------------


@dataclass
class PlainFrame:
    """A round frame of the plain filter: all of the sender's running sums, every link's
    baseline, what it took from whom, and the close handshake."""

    sender: int
    seq: int
    sigma: Floats
    to: dict[int, int]  # receiver -> its link's epoch
    baseline: dict[int, Floats]  # receiver -> the link's baseline
    took: dict[int, int]  # sender heard lately -> the newest of its frames taken
    reports: dict[tuple[int, int], Floats]  # (sender of a dead link into me, epoch) -> rho
    acks: set[tuple[int, int]]  # (receiver, epoch) of dead links of mine taken back


@dataclass
class _In:
    epoch: int
    rho: Floats


@dataclass
class _Dead:
    sigma: Floats
    baseline: Floats
    closed_seq: int


@dataclass
class PlainStream:
    """Sensor `me`'s running-sums filter (DESIGN.md §3.4-§3.7), the plain way."""

    me: int
    c: int
    rounds: int
    tolerance: float
    refresh: int
    min_z: float = 0.0  # the least z an estimate is taken at (DESIGN.md §3.5)
    mass: Floats = field(init=False)
    own: Floats = field(init=False)  # its readings: (m / V, 1 / V) summed
    flow: dict[int, Floats] = field(default_factory=dict)  # j -> credited from j less sent j
    sigma: Floats = field(init=False)
    last_pushed: Floats = field(init=False)
    out: dict[int, tuple[int, Floats]] = field(default_factory=dict)  # i -> (epoch, baseline)
    into: dict[int, _In] = field(default_factory=dict)
    seen: dict[int, int] = field(default_factory=dict)
    seen_tick: dict[int, int] = field(default_factory=dict)
    dead: dict[tuple[int, int], _Dead] = field(default_factory=dict)  # (i, epoch)
    closed: dict[tuple[int, int], Floats] = field(default_factory=dict)  # (j, epoch)
    acks: dict[tuple[int, int], int] = field(default_factory=dict)  # (i, epoch) -> tick
    since: int = NEVER

    def __post_init__(self) -> None:
        self.mass = np.zeros((self.c, 2))
        self.own = np.zeros((self.c, 2))
        self.sigma = np.zeros((self.c, 2))
        self.last_pushed = np.full(self.c, np.nan)

    def inject(self, cells: list[int], values: list[float], variances: list[float]) -> None:
        """A reading m of variance V adds (m / V, 1 / V)."""
        for k, m, v in zip(cells, values, variances, strict=True):
            for held in (self.mass, self.own):
                held[k, 0] += m / v
                held[k, 1] += 1.0 / v

    def _pushes(self, cell: int, counter: int, spread: float) -> bool:
        """DESIGN.md §3.7: where it holds mass, a cell whose estimate moved by more than the
        tolerance times the spread since its last push, or never pushed, or due a refresh
        (every `refresh` rounds, phase (cell + me) mod refresh)."""
        y, z = self.mass[cell]
        if not z > 0:
            return False
        if self.tolerance == 0.0:
            return True
        last = self.last_pushed[cell]
        if math.isnan(last) or abs(y / z - last) > self.tolerance * spread:
            return True
        return (cell + self.me) % self.refresh == (-counter) % self.refresh

    def send(self, tick: int, round_: int, receivers: list[int]) -> PlainFrame:
        seq = seq_of(tick, round_)
        for i in [i for i in self.out if i not in receivers]:  # links that died
            epoch, baseline = self.out.pop(i)
            self.dead[(i, epoch)] = _Dead(self.sigma.copy(), baseline, seq)
        for i in receivers:  # links born: the baseline is sigma before the first frame
            if i not in self.out:
                self.out[i] = (seq, self.sigma.copy())
        if receivers:
            counter = tick * self.rounds + round_ - 1
            known = [y / z for y, z in self.mass if z > 0]
            spread = max(known) - min(known) if known else 0.0
            shares = 1.0 + len(receivers)
            for cell in [k for k in range(self.c) if self._pushes(k, counter, spread)]:
                y, z = self.mass[cell]
                self.last_pushed[cell] = y / z
                share = self.mass[cell] / shares
                self.mass[cell] = share
                self.sigma[cell] = self.sigma[cell] + share
                for i in receivers:  # a share to each: sent
                    self._flow(i)[cell] -= share
        for key in [k for k, at in self.acks.items() if at < tick - ACK_TICKS]:
            del self.acks[key]
        lately = {j for j, at in self.seen_tick.items() if at >= tick - ACK_TICKS}
        return PlainFrame(
            self.me,
            seq,
            self.sigma.copy(),
            {i: self.out[i][0] for i in receivers},
            {i: self.out[i][1] for i in receivers},
            {j: self.seen[j] for j in lately | set(self.into)},
            {k: r.copy() for k, r in self.closed.items()},
            set(self.acks),
        )

    def receive(self, frames: list[PlainFrame], tick: int) -> None:
        """The frames heard, by sender: each credits sigma - rho on the link it names me on;
        then what they settle of my dead links comes back."""
        total, credited, taken = np.zeros((self.c, 2)), False, []
        for f in frames:
            j = f.sender
            if f.seq <= self.seen.get(j, -1):
                continue  # stale: its sums are covered already
            self.seen[j], self.seen_tick[j] = f.seq, tick
            taken.append(f)
            for i, e in f.acks:
                if i == self.me:
                    self.closed.pop((j, e), None)
            epoch = f.to.get(self.me, -1)
            link = self.into.get(j)
            if link is not None and link.epoch != epoch:  # no longer sent to me on it
                self.closed[(j, link.epoch)] = link.rho.copy()
                del self.into[j]
                link = None
            if epoch < 0 or epoch < self.since:
                continue
            if link is None:
                link = self.into[j] = _In(epoch, f.baseline[self.me].copy())
            total = total + (f.sigma - link.rho)
            self._flow(j)[:] += f.sigma - link.rho
            link.rho = f.sigma.copy()
            credited = True
        if credited:
            self.mass = self.mass + total
        self._take_back(taken, tick)

    def _take_back(self, taken: list[PlainFrame], tick: int) -> None:
        """What the frames taken settle of my dead links, in sender order, each sender's in
        epoch order: its rest, sigma_final - rho (or - baseline, never held), comes back."""
        back, amounts = np.zeros((self.c, 2)), 0
        for f in taken:
            i = f.sender
            for j, e in f.reports:
                if j == self.me and (i, e) not in self.dead:
                    self.acks[(i, e)] = tick  # taken back already: say so again
            for (who, e), dead in sorted(self.dead.items()):
                if who != i:
                    continue
                report = f.reports.get((self.me, e))
                if report is None and f.took.get(self.me, -1) < dead.closed_seq:
                    continue  # i may still hold that link
                rest = dead.sigma - (dead.baseline if report is None else report)
                back = back + rest
                self._flow(i)[:] += rest  # sent, then taken back: not sent
                amounts += 1
                del self.dead[(who, e)]
                self.acks[(i, e)] = tick
        if amounts:
            self.mass = self.mass + back

    def _flow(self, j: int) -> Floats:
        if j not in self.flow:
            self.flow[j] = np.zeros((self.c, 2))
        return self.flow[j]

    def undo(self, j: int) -> None:
        """j is gone: all that ever passed between us goes back where it came from, and every
        link with it goes."""
        self.mass = self.mass - self.flow.pop(j, np.zeros((self.c, 2)))
        self.out.pop(j, None)
        self.into.pop(j, None)
        for key in [k for k in self.dead if k[0] == j]:
            del self.dead[key]
        for key in [k for k in self.closed if k[0] == j]:
            del self.closed[key]
        self.seen.pop(j, None)
        self.seen_tick.pop(j, None)

    def estimate(self) -> Floats:
        """y / z where z is above `min_z`; elsewhere the estimate last pushed (NaN: never)."""
        out = self.last_pushed.copy()
        for k, (y, z) in enumerate(self.mass):
            if z > self.min_z:
                out[k] = y / z
        return out


# -- whom a sensor sends to -----------------------------------------------------------------


@dataclass
class PlainLinks:
    """DESIGN.md §3.6: D_j(t) is whose beacon j heard this tick, plus, for up to `hold` ticks
    over a lost beacon, one whose link lost frames lately and whose last beacon,
    dead-reckoned, puts it within 0.9 r."""

    me: int
    hold: int
    r: float
    dt: float
    heard: dict[int, int] = field(default_factory=dict)  # any frame: the tick
    missed: dict[int, int] = field(default_factory=dict)  # expected, not heard: the tick
    beacons: dict[int, tuple[int, Floats, Floats]] = field(default_factory=dict)

    def beacon(self, tick: int, j: int, q: Floats, p: Floats) -> None:
        self.heard[j] = tick
        self.beacons[j] = (tick, q, p)

    def receivers(self, tick: int, q: Floats) -> list[int]:
        out = []
        for j, (at, qj, pj) in self.beacons.items():
            if j == self.me:
                continue
            if at == tick:
                out.append(j)
                continue
            lately = self.heard.get(j, NEVER) >= tick - self.hold + 1
            lossy = self.missed.get(j, NEVER) >= tick - self.hold
            guess = qj + pj * (self.dt * (tick - at))
            if lately and lossy and np.linalg.norm(guess - q) <= 0.9 * self.r:
                out.append(j)
        return sorted(out)

    def round_heard(self, tick: int, heard: list[int], receivers: list[int]) -> None:
        for j in heard:
            self.heard[j] = tick
        for i in receivers:
            if i not in heard:
                self.missed[i] = tick


# -- the paper's filters and the per-tick ratio filter ---------------------------------------


@dataclass
class PlainPaper:
    """DESIGN.md §2.6-§2.7, for one sensor's tick: per own cell k, CF1 over the neighbours
    that observe k under design 1 (w_ij = c1w / (V_i + V_j), eqs 14-16) and design 2
    (w_ii = c2w / V_i, w_ij = (1 - w_ii) / |N_i^k|, eqs 20-22), each with its CF2 (Metropolis
    weights, eq 27, from y(0) = w_ii of its design). A round with a neighbour's frame lost
    leaves that neighbour's terms out, w_ii taken over the links heard."""

    cells: list[int]
    values: list[float]
    variances: list[float]
    c1w: float
    c2w: float
    # per own cell: neighbour -> its variance there (from its beacon)
    nbrs: list[dict[int, float]] = field(default_factory=list)
    state: list[list[float]] = field(default_factory=list)  # x1, y1, x2, y2 per own cell

    def begin(self, beacons: dict[int, dict[int, float]]) -> None:
        """`beacons`: neighbour -> its cells' variances (what its beacon said)."""
        self.nbrs, self.state = [], []
        for k, m, v in zip(self.cells, self.values, self.variances, strict=True):
            mine = {j: cells[k] for j, cells in sorted(beacons.items()) if k in cells}
            self.nbrs.append(mine)
            w1_self = 1.0
            for vj in mine.values():
                w1_self -= self.c1w / (v + vj)
            self.state.append([m, w1_self, m, self.c2w / v])

    def degree(self) -> list[float]:
        return [float(len(n)) for n in self.nbrs]

    def step(self, frames: dict[int, dict[int, tuple[list[float], float]]]) -> None:
        """`frames`: neighbour heard -> its (state, |N_j^k|) per cell."""
        new = []
        for k, (cell, v) in enumerate(zip(self.cells, self.variances, strict=True)):
            deg = float(len(self.nbrs[k]))
            w2 = (1.0 - self.c2w / v) / deg if deg else 0.0
            sums_w, sums_wx = [0.0] * 4, [0.0] * 4
            for j, vj in self.nbrs[k].items():
                got = frames.get(j, {}).get(cell)
                if got is None:
                    continue
                x_j, deg_j = got
                wm = 1.0 / (1.0 + max(deg, deg_j))
                for col, w in enumerate((self.c1w / (v + vj), wm, w2, wm)):
                    sums_w[col] += w
                    sums_wx[col] += w * x_j[col]
            new.append([(1.0 - sums_w[c]) * self.state[k][c] + sums_wx[c] for c in range(4)])
        self.state = new


@dataclass
class PlainRatio:
    """DESIGN.md §3.3, for one sensor's tick: Metropolis consensus on (m / V, 1 / V) over
    every cell, on the radio degrees (eq 27); a cell it did not observe starts at 0."""

    c: int
    degree: int
    state: Floats = field(init=False)

    def begin(self, cells: list[int], values: list[float], variances: list[float]) -> None:
        self.state = np.zeros((self.c, 2))
        for k, m, v in zip(cells, values, variances, strict=True):
            self.state[k] = [m / v, 1.0 / v]

    def step(self, frames: list[tuple[Floats, int]]) -> None:
        """`frames`: each neighbour heard's (state, radio degree), in id order."""
        sum_w, sum_wx = 0.0, np.zeros((self.c, 2))
        for x_j, deg_j in frames:
            w = 1.0 / (1.0 + max(self.degree, deg_j))
            sum_w += w
            sum_wx = sum_wx + w * x_j
        self.state = (1.0 - sum_w) * self.state + sum_wx


# -- the flocking control ---------------------------------------------------------------------


def plain_control(
    q: Floats, p: Floats, nbr_q: list[Floats], nbr_p: list[Floats], q_t: Floats, p_t: Floats,
    gains: dict[str, float],
) -> Floats:  # fmt: skip
    """u_i = f_alpha + f_t (eqs 33-40), for one sensor from its neighbours' beacons."""
    eps, h, a, b = gains["eps"], gains["h"], gains["a"], gains["b"]

    def sigma(z: Floats) -> float:  # eq 33
        return (math.sqrt(1.0 + eps * float(z @ z)) - 1.0) / eps

    def bump(z: float) -> float:  # eq 36
        if z < h:
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * (z - h) / (1.0 - h))) if z < 1.0 else 0.0

    c = abs(a - b) / math.sqrt(4.0 * a * b)

    def phi_alpha(z: float) -> float:  # eq 35
        s = z - gains["d_alpha"] + c
        return bump(z / gains["r_alpha"]) * 0.5 * ((a + b) * s / math.sqrt(1.0 + s * s) + (a - b))

    grad, cons = np.zeros_like(q), np.zeros_like(q)
    for qj, pj in zip(nbr_q, nbr_p, strict=True):
        z = qj - q
        n_ij = z / math.sqrt(1.0 + eps * float(z @ z))  # eq 37
        grad = grad + phi_alpha(sigma(z)) * n_ij
        cons = cons + bump(sigma(z) / gains["r_alpha"]) * (pj - p)  # eq 38
    f_alpha = gains["c1_alpha"] * grad + gains["c2_alpha"] * cons  # eq 34
    q_bar = (q + sum(nbr_q, np.zeros_like(q))) / (1 + len(nbr_q))
    p_bar = (p + sum(nbr_p, np.zeros_like(p))) / (1 + len(nbr_p))
    f_t = (
        -gains["c1_t"] * (q - q_t)
        - gains["c2_t"] * (p - p_t)
        - gains["c1_mc"] * (q_bar - q_t)
        - gains["c2_mc"] * (p_bar - p_t)
    )  # eq 39
    return f_alpha + f_t  # eq 40
