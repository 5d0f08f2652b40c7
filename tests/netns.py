"""The hosts as network namespaces now live in cli/reliability/netns.py (the several-routers
checks use them); this module re-exports them for the tests, and still runs the follower::

    python -m tests.netns follow ...   # the same as python -m coopsense.cli.reliability.netns
"""

from __future__ import annotations

import sys

from coopsense.cli.reliability.netns import (
    CHAIN,
    FOLLOWER,
    GROUPS,
    HOSTS,
    MESH,
    SCENARIO,
    STAR,
    Hosts,
    Link,
    NetnsUnavailableError,
    default_map,
    dev,
    follow,
    known_or_nan,
    last_tick,
    link_addr,
    link_of,
    main,
    wait_for,
)

__all__ = [
    "CHAIN",
    "FOLLOWER",
    "GROUPS",
    "HOSTS",
    "MESH",
    "SCENARIO",
    "STAR",
    "Hosts",
    "Link",
    "NetnsUnavailableError",
    "default_map",
    "dev",
    "follow",
    "known_or_nan",
    "last_tick",
    "link_addr",
    "link_of",
    "main",
    "wait_for",
]

if __name__ == "__main__":
    sys.exit(main())
