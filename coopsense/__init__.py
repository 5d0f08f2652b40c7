"""coopsense: a cooperative-sensing mobile sensor network, emulated over Eclipse Zenoh.

The one import name of the project. Its parts live in the repository's top-level folders and
install under this name (see pyproject.toml's package-dir mapping):

- `coopsense.protocol`: the wire contract (scenario, messages, frames, keys, access rules, bus);
- `coopsense.agents`: the sensors' mathematics and the sensor actors;
- `coopsense.broker_sim`: the world, the radio, the fusion centre and the reference simulation;
- `coopsense.cli`: the `coopsense` command line, the mission library, benchmarks and reports.

In a checkout, this folder holds links to those folders so that `coopsense.*` imports (and
mypy checks) the very files of the checkout; nothing imports them by their folder names.
"""
