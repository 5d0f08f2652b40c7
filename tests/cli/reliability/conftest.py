"""Fixtures of the reliability checks' tests."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from coopsense.cli.reliability.netns import Hosts


@pytest.fixture
def no_namespace_left() -> Iterator[None]:
    """Every namespace a check made (cs-<our pid>-...) is gone when it returns."""
    yield
    ours = f"cs-{os.getpid()}-"
    left = [name for name in Hosts.existing() if name.startswith(ours)]
    assert not left, f"namespaces outlived the check: {left}"
