"""A check over network namespaces run as a test (skipped where namespaces cannot be used);
the fixture `no_namespace_left` is in conftest.py."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.netns import NetnsUnavailableError


def run(check: Callable[[], Check]) -> Check:
    """Run `check`; it must have seen its layout and fault, and its criterion must hold."""
    try:
        done = check()
    except NetnsUnavailableError as err:
        pytest.skip(f"network namespaces cannot be used here: {err}")
    detail = f"{done.name}: {done.measured}"
    assert done.happened, f"the layout or the fault was not seen: {detail}"
    assert done.held, f"the criterion did not hold: {detail}"
    return done
