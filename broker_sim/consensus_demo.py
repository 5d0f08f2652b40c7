"""Fig 4 of the paper: ten sensors around one cell run CF1 under weight designs 1 and 2, and
the ratio filter, on their readings of that cell (the paper's section 5.1), until each converges.

Pure numbers: the placement and the readings come from generators seeded with (seed, a tag of
fig 4's own, purpose), so they never share a stream with the mission's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents import consensus as cf
from coopsense.agents.edges import Groups
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.sensing import measurement_variance
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]


IntArray = NDArray[np.int64]


FIG4_SENSORS = 10


FIG4_PLOT_ITERATIONS = 80


FIG4_TOLERANCE = 1e-3


# Design 1's weights are bounded by the smallest possible variance (19), so it can take
# thousands of iterations; past this many it is reported as not converged (null).
FIG4_MAX_ITERATIONS = 200_000


FIG4_FILTERS = ("design1", "design2", "ratio")


# Fig 4's draws (placement, then readings) come from generators of their own, seeded with
# (seed, this tag, purpose), so they never share a stream with the mission's.
_FIG4_STREAM = 4


@dataclass
class ConsensusDemo:
    """Fig 4's network, readings and each filter's run."""

    positions: FloatArray
    cell_index: int
    cell: FloatArray
    truth: float
    variance: FloatArray
    reading: FloatArray
    degree: FloatArray
    c1w: float
    c2w: float
    histories: dict[str, FloatArray]
    errors: dict[str, FloatArray]
    limits: dict[str, float]
    iterations: dict[str, int | None]


def _connected(n: int, src: IntArray, dst: IntArray) -> bool:
    once = src < dst
    return metrics.largest_component_fraction(n, src[once], dst[once]) == 1.0


def place_demo_sensors(scenario: Scenario, cell: FloatArray) -> FloatArray:
    """FIG4_SENSORS positions in a disc around `cell`, connected under r, from the seed alone.

    The disc lies inside the sensing range, so every sensor observes the cell (eq 4). Draws are
    repeated until the graph is connected and no two sensors are collided; the disc shrinks
    now and then so that a small r still gets a connected draw.
    """
    s = scenario.sensors
    rng = np.random.default_rng([scenario.seed, _FIG4_STREAM, 0])
    radius = min(0.9 * s.sensing_range, 1.2 * s.comm_range)
    for attempt in range(1, 100_001):
        if attempt % 500 == 0:
            radius *= 0.8
        rad = radius * np.sqrt(rng.random(FIG4_SENSORS))
        ang = 2.0 * np.pi * rng.random(FIG4_SENSORS)
        q = cell + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
        gaps = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
        gaps[np.diag_indices(FIG4_SENSORS)] = np.inf
        if gaps.min() <= min(scenario.collision_distance, radius / 10):
            continue
        src, dst = directed_edges(q, s.comm_range)
        if _connected(FIG4_SENSORS, src, dst):
            return q
    raise RuntimeError("could not place a connected fig-4 network")  # pragma: no cover


def _dense(n: int, src: IntArray, dst: IntArray, w: FloatArray) -> FloatArray:
    """The weight matrix of eq 11, W[i, j] = w_ij, w_ii = 1 - sum_j w_ij."""
    mat = np.zeros((n, n))
    mat[dst, src] = w
    mat[np.diag_indices(n)] = cf.self_weights(dst, w, n)
    return mat


def _consensus_limit(mat: FloatArray, x0: FloatArray) -> float:
    """lim W^l x0 = (pi . x0) 1, pi the left Perron vector (pi^T W = pi^T, sum 1).

    That is the plain average for design 1 (doubly stochastic) and a degree-weighted one for
    design 2 (row-stochastic only), which is the paper's defect (DESIGN.md §3.1).
    """
    vals, vecs = np.linalg.eig(mat.T)
    pi = np.real(vecs[:, int(np.argmin(np.abs(vals - 1.0)))])
    return float(pi @ x0 / pi.sum())


def _iterate(
    step: Callable[[FloatArray], FloatArray],
    state: FloatArray,
    estimate: Callable[[FloatArray], FloatArray],
    limit: float,
) -> tuple[FloatArray, FloatArray, int | None]:
    """Run a filter: (estimates of the first FIG4_PLOT_ITERATIONS, errors, iterations to 1e-3).

    errors[l] = max_i |x_i(l) - limit|; the run stops once it is below tolerance (and the plot
    has its iterations) or at FIG4_MAX_ITERATIONS.
    """
    history = [estimate(state)]
    errors = [float(np.max(np.abs(history[0] - limit)))]
    needed: int | None = 0 if errors[0] < FIG4_TOLERANCE else None
    for it in range(1, FIG4_MAX_ITERATIONS + 1):
        if needed is not None and it > FIG4_PLOT_ITERATIONS:
            break
        state = step(state)
        x = estimate(state)
        if it <= FIG4_PLOT_ITERATIONS:
            history.append(x)
        errors.append(float(np.max(np.abs(x - limit))))
        if needed is None and errors[-1] < FIG4_TOLERANCE:
            needed = it
    return np.asarray(history), np.asarray(errors), needed


def _run_filters(
    n: int,
    src: IntArray,
    dst: IntArray,
    weights: dict[str, FloatArray],
    reading: FloatArray,
    variance: FloatArray,
) -> tuple[dict[str, float], dict[str, tuple[FloatArray, FloatArray, int | None]]]:
    """Each of fig 4's filters on the edges (src -> dst) with its `weights` (Metropolis' for
    the ratio filter), from the readings: (its limit, its run by `_iterate`) by filter."""
    groups = Groups(dst, n)

    def linear(w: FloatArray) -> Callable[[FloatArray], FloatArray]:
        return lambda x: cf.consensus_step(x, groups, x[src], w)

    def identity(x: FloatArray) -> FloatArray:
        return x

    def ratio(ab: FloatArray) -> FloatArray:
        return cf.ratio_estimate(ab[:, 0], ab[:, 1])

    w1, w2, wm = weights["design1"], weights["design2"], weights["ratio"]
    inv = 1.0 / variance
    limits = {
        "design1": _consensus_limit(_dense(n, src, dst, w1), reading),
        "design2": _consensus_limit(_dense(n, src, dst, w2), reading),
        # The limit of a over the limit of b, from Metropolis' own matrix (that it is eq 8's
        # weighted average, because the matrix is doubly stochastic, is for the tests to show).
        "ratio": _consensus_limit(_dense(n, src, dst, wm), reading * inv)
        / _consensus_limit(_dense(n, src, dst, wm), inv),
    }
    runs = {
        "design1": _iterate(linear(w1), reading, identity, limits["design1"]),
        "design2": _iterate(linear(w2), reading, identity, limits["design2"]),
        "ratio": _iterate(
            linear(wm), np.column_stack([reading * inv, inv]), ratio, limits["ratio"]
        ),
    }
    return limits, runs


def consensus_demo(scenario: Scenario) -> ConsensusDemo:
    """Fig 4: CF1 under both designs and the ratio filter at one cell (`consensus_step` of
    `agents.consensus`).

    c_2^w is the scenario's. c_1^w is 0.9 of bound (19) at this network's largest degree: the
    scenario's default is sized for its whole swarm (n - 1 neighbours) and would slow design 1
    further for no reason. A c_1^w the scenario sets is used if it is within that bound too,
    since past it some w_ii < 0 and the filter need not converge.
    """
    s, n = scenario.sensors, FIG4_SENSORS
    centres = cell_centres(scenario.grid)
    truth = field_values(scenario.field, centres)
    k = int(np.argmax(truth))
    cell = centres[k]
    q = place_demo_sensors(scenario, cell)
    variance = measurement_variance(np.sum((q - cell) ** 2, axis=1), s.sensing_range, s.c_v)
    rng = np.random.default_rng([scenario.seed, _FIG4_STREAM, 1])
    reading = truth[k] + np.sqrt(variance) * rng.standard_normal(n)

    src, dst = directed_edges(q, s.comm_range)
    degree = np.bincount(dst, minlength=n).astype(np.float64)
    c1w = 0.9 * cf.design1_bound(s.c_v, s.sensing_range, int(degree.max()))
    if scenario.consensus.c1w is not None:
        c1w = min(c1w, scenario.consensus.c1w)
    c2w = scenario.c2w
    weights = {
        "design1": cf.design1_weights(variance[dst], variance[src], c1w),
        "design2": cf.design2_weights(cf.design2_self_weights(variance, c2w)[dst], degree[dst]),
        "ratio": cf.metropolis_weights(degree[dst], degree[src]),
    }
    limits, runs = _run_filters(n, src, dst, weights, reading, variance)
    return ConsensusDemo(
        positions=q,
        cell_index=k,
        cell=cell,
        truth=float(truth[k]),
        variance=variance,
        reading=reading,
        degree=degree,
        c1w=c1w,
        c2w=c2w,
        histories={f: runs[f][0] for f in FIG4_FILTERS},
        errors={f: runs[f][1] for f in FIG4_FILTERS},
        limits=limits,
        iterations={f: runs[f][2] for f in FIG4_FILTERS},
    )


def demo_metrics(demo: ConsensusDemo) -> dict[str, Any]:
    """Fig 4's numbers: the network, each filter's limit and iterations to converge."""
    inv = 1.0 / demo.variance
    return {
        "sensors": FIG4_SENSORS,
        "cell_index": demo.cell_index,
        "cell": [float(c) for c in demo.cell],
        "true_value": demo.truth,
        "degree": [int(d) for d in demo.degree],
        "c1w": demo.c1w,
        "c2w": demo.c2w,
        "tolerance": FIG4_TOLERANCE,
        "max_iterations": FIG4_MAX_ITERATIONS,
        "plain_average": float(demo.reading.mean()),
        "weighted_average_eq8": float(np.sum(demo.reading * inv) / np.sum(inv)),
        "limits": demo.limits,
        "iterations_to_converge": demo.iterations,
    }
