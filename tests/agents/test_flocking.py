import math

import numpy as np
import pytest

from coopsense.agents.flocking import (
    FlockingParams,
    bump,
    flocking_control,
    phi_alpha,
    sigma_norm,
    sigmoid_phi,
)
from coopsense.broker_sim import metrics
from coopsense.broker_sim.dynamics import initial_state, integrate
from coopsense.broker_sim.geometry import directed_edges
from coopsense.protocol.scenario import Scenario


def test_sigma_norm_by_hand() -> None:
    assert math.isclose(sigma_norm(np.array([3.0, 4.0]), 0.1), (math.sqrt(3.5) - 1) / 0.1)
    assert sigma_norm(np.zeros(3), 0.1) == 0.0


def test_bump_by_hand() -> None:
    # eq 36 with h = 0.2: 1 below h, 0.5 half way down the fall, 0 from 1 on
    assert np.allclose(bump(np.array([0.0, 0.1, 0.6, 1.0, 1.5]), 0.2), [1, 1, 0.5, 0, 0])


def test_phi_vanishes_at_zero_and_is_odd_when_a_equals_b() -> None:
    assert abs(sigmoid_phi(np.array(0.0), 2.0, 7.0)) < 1e-12  # c makes phi(0) = 0 (eq 35)
    assert math.isclose(sigmoid_phi(np.array(1.0), 5, 5), -sigmoid_phi(np.array(-1.0), 5, 5))
    assert math.isclose(sigmoid_phi(np.array(1.0), 5, 5), 5 / math.sqrt(2))


def test_phi_alpha_is_zero_at_the_lattice_distance_and_beyond_the_range() -> None:
    p = FlockingParams.from_scenario(Scenario())
    z = np.array([p.d_alpha, p.r_alpha, 2 * p.r_alpha])
    assert np.allclose(phi_alpha(z, p), 0.0)
    assert phi_alpha(np.array([0.5 * p.d_alpha]), p)[0] < 0  # repulsive when too close
    assert phi_alpha(np.array([0.5 * (p.d_alpha + p.r_alpha)]), p)[0] > 0  # attractive


def test_control_of_two_sensors_at_lattice_distance_is_only_tracking() -> None:
    sc = Scenario()
    p = FlockingParams.from_scenario(sc)
    d = sc.lattice_distance
    q = np.array([[0.0, 0.0], [d, 0.0]])
    vel = np.zeros((2, 2))
    src, dst = np.array([1, 0]), np.array([0, 1])
    u = flocking_control(q, vel, src, dst, np.zeros(2), np.zeros(2), p)
    centroid = np.array([d / 2, 0.0])
    assert np.allclose(u[0], -p.c1_mc * centroid)
    assert np.allclose(u[1], -p.c1_t * q[1] - p.c1_mc * centroid)


def test_a_node_computing_alone_gets_the_same_control_bit_for_bit() -> None:
    sc = Scenario()
    p = FlockingParams.from_scenario(sc)
    q, vel = initial_state(sc)
    vel = np.random.default_rng(0).normal(size=vel.shape)
    src, dst = directed_edges(q, sc.sensors.comm_range)
    swarm = flocking_control(q, vel, src, dst, np.zeros(2), np.zeros(2), p)
    i = 7
    nbrs = src[dst == i]
    local = np.r_[[i], nbrs]
    mine = flocking_control(
        q[local],
        vel[local],
        np.arange(1, len(local)),
        np.zeros(len(nbrs), dtype=np.int64),
        np.zeros(2),
        np.zeros(2),
        p,
        n_out=1,
    )
    assert np.array_equal(mine[0], swarm[i])


@pytest.mark.parametrize("dims", [2, 3])
def test_flock_from_a_random_start_forms_a_lattice_and_tracks_the_leader(dims: int) -> None:
    sc = Scenario.model_validate({"seed": 11, "sensors": {"dims": dims, "start_jitter": 0.3}})
    p = FlockingParams.from_scenario(sc)
    q, vel = initial_state(sc)
    r, d = sc.sensors.comm_range, sc.lattice_distance
    q_t, p_t = np.zeros(dims), np.zeros(dims)
    p_t[0] = 0.5  # a leader moving at constant velocity from the flock's corner
    q_t[:2] = q[:, :2].mean(axis=0)
    min_dist, min_component = np.inf, 1.0
    for tick in range(1500):
        src, dst = directed_edges(q, r)
        once = src < dst
        min_component = min(
            min_component, metrics.largest_component_fraction(len(q), src[once], dst[once])
        )
        min_dist = min(min_dist, metrics.min_distance(q, r))
        u = flocking_control(q, vel, src, dst, q_t + p_t * tick * sc.dt, p_t, p)
        q, vel = integrate(q, vel, u, sc.dt)
    src, dst = directed_edges(q, r)
    once = src < dst
    assert min_component == 1.0, "the flock split"
    assert min_dist > sc.collision_distance, "two sensors collided"
    assert metrics.lattice_deviation_energy(q, src[once], dst[once], d) < 0.02 * d * d
    assert metrics.tracking_error(q, q_t + p_t * 1500 * sc.dt) < 0.5
    assert np.allclose(vel.mean(axis=0), p_t, atol=0.05)
