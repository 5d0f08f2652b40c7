"""The push rule: news is pushed, quiet cells keep their mass, and every cell is refreshed."""

import numpy as np

from coopsense.agents.push import estimates, push_cells, refresh_phase, round_counter

REFRESH = 5


def masses(values: list[float], weights: list[float]) -> np.ndarray:
    """One row of (y, z) per cell, for estimates `values` with information `weights`."""
    z = np.array(weights)
    return np.stack([np.array(values) * z, z], axis=-1)[None]


def push(mass: np.ndarray, last: np.ndarray, counter: int, tolerance: float = 0.01) -> np.ndarray:
    phase = refresh_phase(np.array([0]), mass.shape[1], REFRESH)
    pushed, _ = push_cells(mass, last[None], np.array([True]), counter, phase, tolerance, REFRESH)
    return np.asarray(pushed[0], dtype=bool)


def test_with_no_tolerance_every_cell_with_mass_is_pushed() -> None:
    mass = masses([1.0, 2.0, 0.0], [1.0, 1.0, 0.0])
    assert push(mass, estimates(mass)[0], 3, tolerance=0.0).tolist() == [True, True, False]


def test_a_cell_never_pushed_or_moved_beyond_the_tolerance_is_pushed() -> None:
    mass = masses([1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0])
    # the estimates spread over 3; the tolerance is 1% of it: 0.03
    last = np.array([1.0, 2.02, 3.05, np.nan])
    counter = 1  # no cell's refresh is due: (1 + c) % 5 == 0 only for c = 4, which is new anyway
    assert push(mass, last, counter).tolist() == [False, False, True, True]


def test_a_row_without_receivers_pushes_nothing() -> None:
    mass = masses([1.0, 2.0], [1.0, 1.0])
    phase = refresh_phase(np.array([0]), 2, REFRESH)
    pushed, _ = push_cells(mass, np.full((1, 2), np.nan), np.array([False]), 0, phase, 0.0, 5)
    assert not pushed.any()


def test_every_cell_is_refreshed_once_in_refresh_rounds_and_sensors_are_staggered() -> None:
    c = 12
    mass = masses(list(range(c)), [1.0] * c)
    quiet = estimates(mass)[0]  # nothing moved since the last push
    counts = np.zeros(c, dtype=int)
    for counter in range(round_counter(7, 1, 5), round_counter(7, 1, 5) + REFRESH):
        counts += push(mass, quiet, counter)
    assert counts.tolist() == [1] * c
    assert not np.array_equal(
        refresh_phase(np.array([0]), c, 5), refresh_phase(np.array([1]), c, 5)
    )


def test_the_rule_of_many_rows_is_the_rule_of_each_row_alone() -> None:
    rng = np.random.default_rng(1)
    mass = np.abs(rng.normal(size=(4, 30, 2)))
    mass[:, ::7] = 0.0
    last = estimates(mass) + rng.normal(scale=0.01, size=(4, 30))
    ids = np.array([3, 0, 9, 4])
    sends = np.array([True, True, False, True])
    rows, _ = push_cells(mass, last, sends, 17, refresh_phase(ids, 30, 6), 1e-3, 6)
    for r in range(4):
        one, _ = push_cells(
            mass[r : r + 1], last[r : r + 1], sends[r : r + 1], 17,
            refresh_phase(ids[r : r + 1], 30, 6), 1e-3, 6,
        )  # fmt: skip
        assert np.array_equal(one[0], rows[r])
