"""The Python API (coopsense/api.py, re-exported by `import coopsense`)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import coopsense
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.scenario import Scenario

SMALL = {"seed": 3, "ticks": 60, "sensors": {"count": 4}}


def test_import_coopsense_loads_no_numpy_until_the_api_is_used() -> None:
    code = (
        "import sys, coopsense; assert 'numpy' not in sys.modules; "
        "coopsense.Scenario; coopsense.simulate; assert 'numpy' in sys.modules"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr


def test_a_name_the_api_lacks_is_an_attribute_error_naming_it() -> None:
    with pytest.raises(AttributeError, match="'simulat'"):
        _ = coopsense.simulat


def test_simulate_is_the_reference_with_the_radios_losses() -> None:
    sc = coopsense.Scenario.model_validate(SMALL)
    ours = coopsense.simulate(sc, maps=["stream", "ratio"])
    ref = run_reference(sc, with_loss=True, filters=["stream", "ratio"])
    assert sorted(ours.maps) == sorted(ref.maps) == ["ratio-normal", "ratio-weighted", "stream"]
    for name, m in ref.maps.items():
        assert np.array_equal(ours.maps[name], m, equal_nan=True), name


def test_rmse_is_each_maps_root_mean_square_error_against_the_field() -> None:
    sc = Scenario.model_validate(SMALL)
    true = field_values(sc.field, cell_centres(sc.grid))
    maps = np.stack([true, true + 0.5, np.full_like(true, np.nan)])
    assert np.allclose(coopsense.rmse(maps, sc), [0.0, 0.5, np.sqrt(np.mean(true**2))])
    assert np.array_equal(coopsense.truth(sc), true)


@pytest.mark.slow
def test_emulate_in_lockstep_equals_simulate_bit_for_bit() -> None:
    sc = coopsense.Scenario.model_validate(SMALL)
    live = coopsense.emulate(sc, procs=2)
    ref = coopsense.simulate(sc)
    assert np.array_equal(live.trajectory, ref.trajectory)
    assert np.array_equal(live.maps["stream"], ref.maps["stream"], equal_nan=True)
    assert np.array_equal(live.centralized, ref.centralized, equal_nan=True)
