import json
import math

import numpy as np

from coopsense.cli.reports.summary import json_safe, map_stats


def test_json_safe_turns_non_finite_into_null() -> None:
    value = {"a": math.nan, "b": [math.inf, np.float64(2.5)], "c": (np.int64(3),)}
    assert json_safe(value) == {"a": None, "b": [None, 2.5], "c": [3]}
    json.dumps(json_safe(value), allow_nan=False)


def test_map_stats_ratio_to_the_bar() -> None:
    truth = np.array([1.0, 2.0])
    est = np.array([[1.0, 2.0], [1.0, 4.0]])
    stats = map_stats(est, truth, np.array([True, True]), (1.0, 1.0))
    assert stats["rmse_worst"] == math.sqrt(2.0)
    assert stats["rmse_ratio_worst"] == math.sqrt(2.0)
    assert stats["max_error_worst"] == 2.0
    assert stats["known_cells_min"] == 1.0
