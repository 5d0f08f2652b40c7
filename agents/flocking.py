"""Olfati-Saber flocking with leader and local-centroid tracking (eqs 33-40), sans-IO.

The control works over a directed edge list src -> dst (dst hears src), in 2-D or 3-D. The
reference simulation passes the whole swarm; a sensor node passes itself as row 0 and its
neighbours after it, and reads its own control from row 0. Both sum over edges in the same
order, so they compute the same control to the last bit.

Gains for any n (the flock table, `broker_sim/flock_table.py`). The paper's gains are set for its
mission, n = PAPER_COUNT = 20 sensors in 2-D; `FlockingParams.from_scenario` resolves them for
the scenario's n and dimension m by two rules, both the identity at n = 20 in 2-D:

1. Tracking gains scale as beta(n) = min(1, 20 / n) (`tracking_scale`). The tracking terms of
   eq 39 pull every sensor towards the one point q_t (the local centroid qbar_i is about q_i
   itself in a big flock), so the lattice carries a central load k (q_i - q_t), k = c_1^t +
   c_1^mc. Summed from the rim inwards, the pressure at the flock's centre is k n / (2 pi)
   (a disc of n sensors at the density of the alpha-lattice), while the repulsion of eq 35 is
   bounded (|phi| < a). Beyond the paper's 20 sensors the centre is squeezed below d, the
   neighbours' bump weights a_ij (eq 38) grow and the velocity consensus of eq 34 becomes
   unstable at the step dt; for n = 100 under the paper's gains two sensors met within 0.007 d
   and the flock broke into pieces. Scaling c_1^t and c_1^mc by beta holds the centre's
   pressure at the paper's level for any n; each velocity gain scales by sqrt(beta) (so
   c_2 = 2 sqrt(c_1) still holds, critical damping). The internal forces of eq 34 cancel in
   the centroid's motion, so the centroid follows the leader through eq 39 alone, as
   e'' = -k e - c e' - p_t': its natural frequency scales by sqrt(beta), and the leader must
   slow by the same factor so that its velocity steps at the path's corners give the paper's
   tracking error (`agents/coverage.py`).
2. c_2^alpha (when left to its default 2 sqrt(c_1^alpha)) is capped at the step's stability
   bound (`velocity_gain_cap`). Eq 31 is integrated for u held over dt; a mode of the
   velocity consensus with Laplacian eigenvalue lambda (weights a_ij) decays only while
   dt (c_2^alpha a(d) lambda + c_2^t + c_2^mc) < 2. On the densest lattice at distance d,
   lambda_max = 9 a(d) in 2-D (triangular lattice, 6 neighbours) and 16 a(d) in 3-D (fcc, 12
   neighbours). The paper's 2 sqrt(30) = 10.95 is under the 2-D cap (13.2), but over the 3-D one
   (7.4): a 3-D flock of 20 under the paper's gains lost connectivity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import Groups
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PAPER_COUNT = 20  # the paper's n, for which its gains (and leader speed) are set
# lambda_max / a(d) of the densest lattice at distance d: triangular (2-D), fcc (3-D)
LATTICE_LAPLACIAN_MAX = {2: 9.0, 3: 16.0}


def tracking_scale(n: int) -> float:
    """beta(n) = min(1, 20 / n): the tracking gains' factor for n sensors (rule 1 above)."""
    return min(1.0, PAPER_COUNT / n)


def sigma_norm(z: FloatArray, eps: float) -> FloatArray:
    """||z||_sigma = (sqrt(1 + eps ||z||^2) - 1) / eps, over the last axis (eq 33)."""
    norm = (np.sqrt(1.0 + eps * np.sum(z * z, axis=-1)) - 1.0) / eps
    return np.asarray(norm, dtype=np.float64)


def sigma_norm_scalar(x: float, eps: float) -> float:
    """The sigma-norm of a length x (d_alpha = ||d||_sigma, r_alpha = ||r||_sigma)."""
    return (math.sqrt(1.0 + eps * x * x) - 1.0) / eps


def bump(z: FloatArray, h: float) -> FloatArray:
    """rho_h(z): 1 on [0, h), a cosine fall to 0 on [h, 1), 0 beyond (eq 36)."""
    z = np.asarray(z, dtype=np.float64)
    fall = 0.5 * (1.0 + np.cos(np.pi * (z - h) / (1.0 - h)))
    return np.where(z < h, 1.0, np.where(z < 1.0, fall, 0.0))


def sigmoid_phi(z: FloatArray, a: float, b: float) -> FloatArray:
    """phi(z) = 0.5 [(a+b) sigma_1(z+c) + (a-b)], sigma_1(z) = z/sqrt(1+z^2) (eq 35)."""
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    zc = z + c
    return 0.5 * ((a + b) * zc / np.sqrt(1.0 + zc * zc) + (a - b))


@dataclass(frozen=True)
class FlockingParams:
    """Everything eq 40 needs, resolved from a scenario."""

    eps: float
    a: float
    b: float
    h: float
    r_alpha: float
    d_alpha: float
    c1_alpha: float
    c2_alpha: float
    c1_t: float
    c2_t: float
    c1_mc: float
    c2_mc: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> FlockingParams:
        f = scenario.flocking
        c1a, c2a, c1t, c2t, c1mc, c2mc = f.gains
        r_alpha = sigma_norm_scalar(scenario.sensors.comm_range, f.eps)
        d_alpha = sigma_norm_scalar(scenario.lattice_distance, f.eps)
        beta = tracking_scale(scenario.sensors.count)
        if beta < 1.0:  # rule 1; at beta = 1 the gains stay exactly the given ones
            root = math.sqrt(beta)
            c1t, c2t, c1mc, c2mc = c1t * beta, c2t * root, c1mc * beta, c2mc * root
        if f.c2_alpha is None:  # rule 2
            weight = float(bump(np.asarray(d_alpha / r_alpha), f.h))
            cap = velocity_gain_cap(scenario.dt, weight, scenario.sensors.dims, c2t + c2mc)
            if cap > 0:  # a step so long that no gain is stable: left as the user's choice
                c2a = min(c2a, cap)
        return cls(
            eps=f.eps,
            a=f.a,
            b=f.b,
            h=f.h,
            r_alpha=r_alpha,
            d_alpha=d_alpha,
            c1_alpha=c1a,
            c2_alpha=c2a,
            c1_t=c1t,
            c2_t=c2t,
            c1_mc=c1mc,
            c2_mc=c2mc,
        )


def velocity_gain_cap(dt: float, weight: float, dims: int, tracking_damping: float) -> float:
    """The largest c_2^alpha whose velocity consensus is stable at step dt (rule 2 above):
    (2 / dt - c_2^t - c_2^mc) / (a(d) lambda_m), `weight` = a(d) the bump at distance d."""
    return (2.0 / dt - tracking_damping) / (weight * LATTICE_LAPLACIAN_MAX[dims])


def phi_alpha(z: FloatArray, params: FlockingParams) -> FloatArray:
    """phi_alpha(z) = rho_h(z / r_alpha) phi(z - d_alpha) (eq 35)."""
    return bump(z / params.r_alpha, params.h) * sigmoid_phi(z - params.d_alpha, params.a, params.b)


def flocking_control(
    q: FloatArray,
    p: FloatArray,
    src: IntArray,
    dst: IntArray,
    q_t: FloatArray,
    p_t: FloatArray,
    params: FlockingParams,
    n_out: int | None = None,
) -> FloatArray:
    """u_i = f_i^alpha + f_i^t (eq 40) for rows 0..n_out-1 of q, p.

    `src`, `dst` list who hears whom (dst's neighbours N_i are the srcs of its edges), sorted
    by (dst, src); every dst must be < n_out.
    """
    n = len(q) if n_out is None else n_out
    diff_q = q[src] - q[dst]
    # eq 37: n_ij; eq 38: a_ij; eq 34: the gradient and velocity-consensus terms
    n_ij = diff_q / np.sqrt(1.0 + params.eps * np.sum(diff_q * diff_q, axis=1))[:, None]
    z = sigma_norm(diff_q, params.eps)
    a_ij = bump(z / params.r_alpha, params.h)
    grad = phi_alpha(z, params)[:, None] * n_ij
    cons = a_ij[:, None] * (p[src] - p[dst])
    by_dst = Groups(dst, n)  # the runs of dst, found once for the five sums
    f_alpha = params.c1_alpha * by_dst.sum(grad) + params.c2_alpha * by_dst.sum(cons)
    # eq 39: the local centroid of N_i u {i}
    count = 1.0 + by_dst.sum(np.ones(len(dst)))[:, None]
    q_bar = (q[:n] + by_dst.sum(q[src])) / count
    p_bar = (p[:n] + by_dst.sum(p[src])) / count
    f_t = (
        -params.c1_t * (q[:n] - q_t)
        - params.c2_t * (p[:n] - p_t)
        - params.c1_mc * (q_bar - q_t)
        - params.c2_mc * (p_bar - p_t)
    )
    return np.asarray(f_alpha + f_t, dtype=np.float64)
