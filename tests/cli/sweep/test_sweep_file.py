"""A sweep file: the README's reads as it says, and its errors name the file and the entry."""

from __future__ import annotations

from pathlib import Path

import pytest

from coopsense.cli.sweep.grid import SweepError
from coopsense.cli.sweep.sweep_file import read_sweep_file
from tests.readme import snippets

README_SWEEP = ("Many missions: sweeps and error bars", 1)


def test_the_readmes_sweep_file_reads_as_it_says(tmp_path: Path) -> None:
    (block,) = [s for s in snippets() if s.key == README_SWEEP]
    assert block.lang == "toml"
    path = tmp_path / "my-sweep.toml"
    path.write_text(block.body, encoding="utf-8")
    spec = read_sweep_file(path)
    assert spec.scenario == tmp_path / "my.toml"  # beside the sweep file
    assert (spec.seeds, spec.maps) == (20, "all")
    assert [(a.field, a.values) for a in spec.axes] == [
        ("radio.loss", (0, 0.1, 0.3)),
        ("sensors.count", (10, 20, 40)),
    ]


def test_a_file_that_is_not_toml_or_not_there_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("seeds = [", encoding="utf-8")
    with pytest.raises(SweepError, match=r"^sweep file .*bad\.toml does not parse: "):
        read_sweep_file(bad)
    with pytest.raises(SweepError, match=r"^sweep file .*nope\.toml: cannot be read: "):
        read_sweep_file(tmp_path / "nope.toml")
    zero = tmp_path / "zero.toml"
    zero.write_text("seeds = 0\n", encoding="utf-8")
    with pytest.raises(SweepError, match=r"^sweep file .*zero\.toml: seeds: Input should be"):
        read_sweep_file(zero)
