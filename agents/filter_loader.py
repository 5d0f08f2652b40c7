"""Finding a user filter from its spec: `path/to/file.py:ClassName`, or an entry point name.

`load_filter` imports the class once per process (by spec) and checks it is a filter;
`check_filters` also builds one per spec, so that a bad spec is refused before a mission
starts, with a one-line reason naming it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from functools import cache
from importlib.metadata import entry_points
from pathlib import Path

from coopsense.agents.filter_api import SensorFilter
from coopsense.agents.user_filter import NAME
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.user_arrays import KINDS

ENTRY_POINT_GROUP = "coopsense.filters"


class FilterSpecError(ValueError):
    """A user filter's spec that names no usable filter; the message says why, in one line
    (`spec`: the spec, once known)."""

    def __init__(self, why: str, spec: str = "") -> None:
        super().__init__(f"{spec!r}: {why}" if spec else why)
        self.why, self.spec = why, spec


@cache
def load_filter(spec: str) -> type[SensorFilter]:
    """The filter class `spec` names: `path.py:ClassName` (a relative path from the working
    directory) or an installed entry point of the group coopsense.filters. Raises
    FilterSpecError."""
    if ":" in spec:
        path, _, name = spec.rpartition(":")
        found = getattr(_module(path.strip()), name.strip(), None)
        if found is None:
            raise FilterSpecError(f"the file has no class {name.strip()}")
    else:
        points = entry_points(group=ENTRY_POINT_GROUP).select(name=spec.strip())
        if not points:
            raise FilterSpecError(
                f"neither path.py:ClassName nor an installed filter (entry point group "
                f"{ENTRY_POINT_GROUP})"
            )
        try:
            found = next(iter(points)).load()
        except Exception as err:  # noqa: BLE001 - the user's code: any error is a bad spec
            raise FilterSpecError(f"loading its entry point raised {_said(err)}") from None
    if not (isinstance(found, type) and issubclass(found, SensorFilter)):
        raise FilterSpecError(
            f"{spec.rpartition(':')[2].strip()} is not a filter: make it a subclass of "
            "coopsense.agents.filter_api.SensorFilter"
        )
    _check_declarations(found)
    return found


def _check_declarations(found: type[SensorFilter]) -> None:
    """Raise FilterSpecError unless the class's ARRAYS, BEACON, LISTS, HEARS and LINKS are
    as `SensorFilter` says."""
    for declared in ("ARRAYS", "BEACON"):
        arrays = getattr(found, declared, None)
        if not isinstance(arrays, dict) or not all(
            _named(k) and _columns(v) for k, v in arrays.items()
        ):
            raise FilterSpecError(
                f"its {declared} must map names (letters, digits, _) to columns from 1 to 2**31 - 1"
            )
    lists = getattr(found, "LISTS", None)
    if not isinstance(lists, dict) or not all(
        _named(k) and isinstance(v, tuple) and len(v) == 2 and v[0] in _LIST_DTYPES
        and _columns(v[1])
        for k, v in lists.items()
    ):  # fmt: skip
        raise FilterSpecError(
            'its LISTS must map names (letters, digits, _) to ("int64" or "float64", columns >= 1)'
        )
    if set(lists) & set(found.ARRAYS):
        raise FilterSpecError("a name is in both its ARRAYS and its LISTS")
    if getattr(found, "HEARS", None) not in ("neighbours", "in_range"):
        raise FilterSpecError('its HEARS must be "neighbours" or "in_range"')
    if type(getattr(found, "LINKS", None)) is not bool:
        raise FilterSpecError("its LINKS must be True or False")


_LIST_DTYPES = tuple(str(dtype) for dtype in KINDS.values())  # what the wire carries


def _named(key: object) -> bool:
    return isinstance(key, str) and NAME.fullmatch(key) is not None


def _columns(value: object) -> bool:
    return type(value) is int and 1 <= value <= _MAX_COLUMNS


_MAX_COLUMNS = 2**31 - 1  # what the wire's i4 holds (protocol.user_arrays)


def _module(path: str) -> object:
    file = Path(path).expanduser()
    if not file.is_file():
        raise FilterSpecError(f"no such file {path}")
    name = "coopsense_user_filter_" + hashlib.sha256(str(file.resolve()).encode()).hexdigest()[:12]
    loader = importlib.util.spec_from_file_location(name, file)
    if loader is None or loader.loader is None:
        raise FilterSpecError("not a Python file")
    module = importlib.util.module_from_spec(loader)
    sys.modules[name] = module  # dataclasses and pickling look their module up here
    try:
        loader.loader.exec_module(module)
    except Exception as err:  # noqa: BLE001 - the user's code: any error is a bad spec
        del sys.modules[name]
        raise FilterSpecError(f"importing the file raised {_said(err)}") from None
    return module


def _said(err: BaseException) -> str:
    """An exception in one line."""
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def load_filters(scenario: Scenario) -> list[type[SensorFilter]]:
    """The classes of `scenario.consensus.user_filters`, in order. Raises FilterSpecError
    naming the spec."""
    out = []
    for spec in scenario.consensus.user_filters:
        try:
            out.append(load_filter(spec))
        except FilterSpecError as err:
            raise FilterSpecError(err.why, spec) from None
    return out


def check_filters(scenario: Scenario) -> None:
    """Load every user filter of `scenario` and build one (as sensor 0): raise
    FilterSpecError naming the spec if any cannot be."""
    for spec, cls in zip(scenario.consensus.user_filters, load_filters(scenario), strict=True):
        try:
            cls(scenario, 0)
        except Exception as err:  # noqa: BLE001 - the user's code: any error is a bad spec
            raise FilterSpecError(f"building it raised {_said(err)}", spec) from None
