"""The Foxglove side of the live view (`cli.mission.view`): the SDK's WebSocket server, the
swarm's channels on a context of their own, and the shown sensor and map as the server's
parameters (Foxglove's Parameters panel: `agent`, `variant`).

A channel is a recording's (`broker_sim.foxglove_view`): the same topic, schema and encoding.
The server speaks the subprotocol `foxglove.sdk.v1` (foxglove-sdk 0.30); it is started before
the swarm is known, so that a port in use is said at once, and advertises the channels once it
is (`Served.show`).
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

import foxglove
from foxglove import Channel, Context, Parameter, Schema
from foxglove.websocket import Capability, Client, ServerListener, WebSocketServer

from coopsense.agents.fusion import scenario_maps
from coopsense.broker_sim import foxglove_view as fv
from coopsense.broker_sim.foxglove_view import Shown
from coopsense.cli.mission.snapshot import snapshot_schema
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765  # Foxglove's own default connection
_FIXED = (
    (fv.SENSORS, fv.SCENE),
    (fv.LINKS, fv.SCENE),
    (fv.LEADER, fv.SCENE),
    (fv.TRUTH, fv.GRID),
    (fv.CENTRALIZED, fv.GRID),
    (fv.SHOWN, fv.GRID),
)


class ViewError(RuntimeError):
    """The viewer cannot serve: the message names the option to change; `code` is the exit
    code (1: it cannot listen; 2: a choice the swarm cannot meet)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ViewOptions:
    """How a viewer serves: `interval` s between map fetches, each query bounded by `timeout`
    s; `agent`'s map `variant` (None: the scenario's answer) on foxglove/maps/shown; with
    `every_sensor`, every sensor's maps on channels of their own."""

    interval: float = 1.0
    timeout: float = 2.0
    agent: int = 0
    variant: str | None = None
    every_sensor: bool = False


class Choice(ServerListener):
    """The shown sensor and map, as Foxglove's Parameters panel sees and sets them (its calls
    come from the server's own threads: each is one attribute read or write). The
    parameters the SDK's listener protocol passes that are not used here are `client` and
    `request_id`."""

    def __init__(self, agent: int, variant: str | None) -> None:
        self.agent, self.variant = agent, variant
        # until the swarm's scenario is known, nothing can be set
        self.n = 0
        self.maps: tuple[str, ...] = ()

    def know(self, scenario: Scenario) -> None:
        """The swarm's scenario: which sensors and maps can be chosen."""
        self.n, self.maps = scenario.sensors.count, scenario_maps(scenario.consensus)

    def parameters(self) -> list[Parameter]:
        return [
            Parameter("agent", value=self.agent),
            Parameter("variant", value=self.variant or ""),
        ]

    def on_get_parameters(
        self,
        client: Client,  # noqa: ARG002
        param_names: list[str],
        request_id: str | None = None,  # noqa: ARG002
    ) -> list[Parameter]:
        return [p for p in self.parameters() if not param_names or p.name in param_names]

    def on_set_parameters(
        self,
        client: Client,  # noqa: ARG002
        parameters: list[Parameter],
        request_id: str | None = None,  # noqa: ARG002
    ) -> list[Parameter]:
        """A sensor the swarm has and a map its sensors hold are taken; anything else is
        left as it was (the answer says what holds)."""
        for p in parameters:
            value = p.get_value()
            if p.name == "agent" and isinstance(value, int | float) and value in range(self.n):
                self.agent = int(value)
            elif p.name == "variant" and isinstance(value, str) and value in ("", *self.maps):
                self.variant = value or None
        return self.parameters()


class Channels:
    """The Foxglove channels of one swarm on `context`, and what is subscribed to them."""

    def __init__(self, context: Context, keys: Keys, scenario: Scenario, *, every: bool) -> None:
        def channel(rest: str, schema_name: str) -> Channel:
            fs = fv.schema(schema_name)
            made = Schema(name=fs.name, encoding=fs.encoding, data=fs.data)
            topic = f"{keys.prefix}/{rest}"
            return Channel(topic, schema=made, message_encoding=fs.encoding, context=context)

        self.by_topic = {rest: channel(rest, kind) for rest, kind in _FIXED}
        self.counters = Channel(
            f"{keys.prefix}/{fv.COUNTERS}", schema=snapshot_schema(), context=context
        )
        self.sensors: list[str] = []
        if every:
            for variant in scenario_maps(scenario.consensus):
                for i in range(scenario.sensors.count):
                    rest = fv.sensor_map(variant, i)
                    self.by_topic[rest] = channel(rest, fv.GRID)
                    self.sensors.append(rest)

    def wanted(self, rest: str) -> bool:
        return self.by_topic[rest].has_sinks()

    def any_sensor_wanted(self) -> bool:
        return any(self.wanted(rest) for rest in self.sensors)

    def log(self, shown: Shown, time_ns: int) -> None:
        chan = self.by_topic.get(shown.topic)
        if chan is not None and chan.has_sinks():
            chan.log(shown.data, log_time=time_ns)

    def close(self) -> None:
        for chan in (*self.by_topic.values(), self.counters):
            chan.close()


Flags = tuple[str, str]  # the options a host and a port were given with, for errors
FLAGS: Flags = ("--host", "--port")


def start_server(
    host: str, port: int, swarm: str, choice: Choice, context: Context, flags: Flags = FLAGS
) -> WebSocketServer:
    """The SDK's WebSocket server on `host`:`port` (0: a free port), offering the Parameters
    capability; raises ViewError naming the port (as its option `flags` say) when it cannot
    listen."""
    try:
        return foxglove.start_server(
            name=f"coopsense swarm {swarm}",
            host=host,
            port=port,
            capabilities=[Capability.Parameters],
            server_listener=choice,
            context=context,
        )
    except RuntimeError as err:
        why = str(err).removeprefix("FoxgloveError: ")
        if "in use" in why:
            raise ViewError(
                f"{flags[1]} {port}: {host}:{port} is in use (another viewer, or a Foxglove "
                "bridge?); choose another port"
            ) from None
        said = f"{flags[0]} {host} {flags[1]} {port}"
        raise ViewError(f"{said}: cannot listen there ({why})") from None


@dataclass
class Served:
    """A viewer's server and the shown map's choice (`open_view`), and once the swarm is known
    its channels (`show`). The SDK's context that binds them is held here, for the server
    keeps no reference of its own (a context dropped leaves a server that advertises
    nothing)."""

    server: WebSocketServer
    choice: Choice
    context: Context
    host: str = DEFAULT_HOST
    channels: Channels | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def show(self, keys: Keys, scenario: Scenario, *, every: bool) -> Channels:
        """Advertise the swarm's channels."""
        self.choice.know(scenario)
        if self.channels is None:
            self.channels = Channels(self.context, keys, scenario, every=every)
        return self.channels

    def close(self) -> None:
        if self.channels is not None:
            self.channels.close()
        self.server.stop()


def open_view(
    host: str, port: int, swarm: str, options: ViewOptions, flags: Flags = FLAGS
) -> Served:
    """The server listening on `host`:`port`, with a context of its own (ViewError, naming
    the options `flags`, when it cannot listen); it advertises nothing until `Served.show`."""
    context = Context()
    choice = Choice(options.agent, options.variant)
    server = start_server(host, port, swarm, choice, context, flags)
    return Served(server, choice, context, host)


def free_port(host: str, flags: Flags = FLAGS) -> int:
    """A port free on `host` now (for a viewer in another process, which checks it again);
    ViewError naming the host's option if nothing can listen there."""
    try:
        with socket.socket() as sock:
            sock.bind((host, 0))
            port: int = sock.getsockname()[1]
    except OSError as err:
        raise ViewError(f"{flags[0]} {host}: cannot listen there ({err.strerror or err})") from None
    return port


def probe_port(host: str, port: int, swarm: str, flags: Flags = FLAGS) -> None:
    """Raise ViewError (naming the options `flags`) if a viewer cannot listen on
    `host`:`port`: the server is started there and stopped again."""
    open_view(host, port, swarm, ViewOptions(), flags).close()
