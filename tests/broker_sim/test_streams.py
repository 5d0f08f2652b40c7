import numpy as np

from coopsense.broker_sim.streams import Stream, hash64, normal, uniform


def test_a_draw_depends_only_on_its_coordinates() -> None:
    whole = uniform(7, Stream.NOISE, 3, np.arange(100))
    one = uniform(7, Stream.NOISE, 3, np.array([42]))
    assert one[0] == whole[42]


def test_streams_and_seeds_are_independent() -> None:
    a = hash64(1, Stream.NOISE, np.arange(1000))
    assert not np.array_equal(a, hash64(1, Stream.LOSS, np.arange(1000)))
    assert not np.array_equal(a, hash64(2, Stream.NOISE, np.arange(1000)))
    assert len(np.unique(a)) == 1000


def test_uniform_is_open_and_flat() -> None:
    u = uniform(0, Stream.LOSS, np.arange(200_000))
    assert u.min() > 0.0
    assert u.max() < 1.0
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    # each bin expects 20000 with sd ~134; 6 sd is a tolerance that a real bias would break
    assert np.all(np.abs(counts - 20_000) < 6 * 134)


def test_normal_has_unit_moments() -> None:
    z = normal(5, Stream.NOISE, np.arange(200_000))
    assert abs(z.mean()) < 0.015
    assert abs(z.var() - 1.0) < 0.02
