"""The Zenoh bus: the only module that imports zenoh.

One `Bus` per process wraps one zenoh session and turns zenoh's callbacks into asyncio-friendly
`Inbox` queues. Zenoh 1.x has no asyncio API and runs callbacks on its own threads, so every
callback here only converts the sample to plain Python values and appends it to a deque; the
event loop is woken at most once per burst, not once per message (each wake-up makes zenoh's
thread and the loop contend for the GIL), and under sustained load at most once per
millisecond. `coopsense bench bus` prints the rate this reaches against raw zenoh-python's.
Nothing here calls zenoh or blocks inside a callback.

What is reliable and what may be lost:

- Zenoh's defaults are reliability RELIABLE and congestion control DROP: links do not lose
  messages, but one that finds a transmit queue full (the publisher's, or the router's towards
  a slow subscriber) is dropped after about a millisecond. ``publisher(key, block=True)`` waits
  instead, which blocks the event loop while it waits.
- A put while the session has no router (lost, being restarted) goes nowhere and raises
  nothing: zenoh drops it. `Bus.routers` says whether the session has one now; a client
  session reconnects by itself, and the parts make good what was lost (DESIGN.md §7.3).
- A subscription made just before a put may miss it: declarations take a round trip to the
  router. ``Publisher.wait_matched`` waits until some subscriber matches, which is necessary
  but was seen not to be sufficient on an overloaded machine (the first put after it lost, in
  1 of 40 fresh session pairs): a first message that matters needs an acknowledgement.
- An `Inbox` is bounded: when full it sheds the *oldest* item and counts it in ``shed``.
- After `Bus.close` every put raises `BusClosedError`, inboxes are closed (items already queued can
  still be drained, then `InboxClosed` is raised) and late zenoh callbacks are ignored.
"""

from __future__ import annotations

import asyncio
import atexit
import base64
import contextlib
import functools
import json
import re
import socket
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Generic, Literal, NamedTuple, Protocol, Self, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, field_validator, model_validator

from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import as_json, is_json_form
from coopsense.protocol.encodings import encoding_of
from coopsense.protocol.reach import Trust, why_unreachable

T = TypeVar("T")

_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>\S+)")
_HOST_PORT_PROTOS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_CLOSE_TIMEOUT = 5.0
_EXIT_TIMEOUT = 30.0  # seconds: at the process's exit, for the sessions still closing


class BusError(RuntimeError):
    """A zenoh operation failed; the message says which one."""


class BusClosedError(BusError):
    """The bus was used after `Bus.close`."""


class InboxClosed(Exception):  # noqa: N818 (the name callers catch)
    """Raised by an empty `Inbox` once it is closed: nothing more will arrive."""


def _check_endpoint(endpoint: str) -> str:
    match = _ENDPOINT.fullmatch(endpoint)
    if match is None:
        raise ValueError(
            f"endpoint {endpoint!r} must look like 'proto/address', e.g. 'tcp/127.0.0.1:7447'"
        )
    # Zenoh endpoints may carry '?config' and '#metadata' suffixes after the address.
    addr = re.split(r"[?#]", match["addr"], maxsplit=1)[0]
    if match["proto"] in _HOST_PORT_PROTOS:
        host, _, port = addr.rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ValueError(
                f"endpoint {endpoint!r}: a {match['proto']} address must be host:port "
                "with a port in 0..65535"
            )
    return endpoint


def local_endpoint(endpoint: str) -> str:
    """Where a session on this machine connects to reach a router listening on `endpoint`:
    the same, with an any-address host (0.0.0.0, [::]) made loopback."""
    proto, _, addr = endpoint.partition("/")
    host, _, rest = addr.rpartition(":")
    loopback = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host)  # noqa: S104 - matched, not bound
    return f"{proto}/{loopback}:{rest}" if loopback else endpoint


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/<host>:<port>`` endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/{host}:{port}"


class ZenohConfigError(ValueError):
    """zenoh refused a setting of a `BusConfig`: `field` is the field it came from
    ("overrides", "config_file", ...), `typed` the setting as it was given (an override as
    typed, the file's path), `why` zenoh's reason in one line; the message says all three."""

    def __init__(self, field: str, typed: str, what: str, exc: BaseException) -> None:
        self.field, self.typed, self.why = field, typed, zenoh_reason(exc)
        super().__init__(f"{typed}: {what}: {self.why}")


_OVERRIDE = re.compile(r"(?P<key>[^=:]+)[=:](?P<value>.*)", re.DOTALL)


def split_override(item: str) -> tuple[str, str]:
    """(key, JSON5 value) of an override written `key=value`, or `key:value` as zenoh-python's
    examples take it (a key holds neither character, so the first of them splits); raises
    ValueError if it is neither."""
    match = _OVERRIDE.fullmatch(item)
    if match is None or not match["key"].strip() or not match["value"].strip():
        raise ValueError(
            f"override {item!r} must look like 'path/to/key=json5value' "
            "(or path/to/key:json5value, as zenoh-python's examples take it)"
        )
    return match["key"].strip(), match["value"].strip()


class BusConfig(BaseModel):
    """How to open a zenoh session.

    Precedence, lowest first: zenoh's defaults, ``config_file``, the fields below, ``overrides``.
    With a ``config_file``, only the fields set explicitly override it, so a file's ``mode`` or
    scouting settings are not silently replaced by this model's defaults.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = []
    listen: list[str] = []
    config_file: Path | None = None
    overrides: list[str] = []
    multicast_scouting: bool = False
    user: str | None = None
    password: str | None = None

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        return [_check_endpoint(ep) for ep in value]

    @field_validator("overrides")
    @classmethod
    def _overrides(cls, value: list[str]) -> list[str]:
        for item in value:
            split_override(item)
        return value

    @field_validator("config_file")
    @classmethod
    def _file_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"zenoh config file {value} does not exist")
        return value

    @model_validator(mode="after")
    def _credentials(self) -> Self:
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password must be given together")
        return self

    def with_lease(self, seconds: float) -> BusConfig:
        """The same, with zenoh's transport lease set to `seconds` (a --cfg of the user's
        setting it still wins: overrides apply in order)."""
        lease = f"transport/link/tx/lease={round(seconds * 1000)}"
        return self.model_copy(update={"overrides": [lease, *self.overrides]})

    @property
    def where(self) -> str:
        """Where this session reaches the swarm, for messages: its endpoints."""
        if self.connect:
            return ", ".join(self.connect)
        if self.listen:
            return "listening on " + ", ".join(self.listen)
        return f"the endpoints of {self.config_file}" if self.config_file else "no endpoint"

    def to_zenoh(self) -> zenoh.Config:
        """Build the zenoh config; raises ZenohConfigError naming the field and the setting
        zenoh rejected (an unknown key of an override, a file it cannot read), in one line."""
        try:
            cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except zenoh.ZError as exc:
            file = str(self.config_file)
            raise ZenohConfigError("config_file", file, "zenoh cannot read it", exc) from exc
        explicit = self.model_fields_set if self.config_file else set(type(self).model_fields)
        settings: list[tuple[str, str, str]] = []  # (field, zenoh's key, its JSON5 value)
        if "mode" in explicit:
            settings.append(("mode", "mode", json.dumps(self.mode)))
        if "connect" in explicit and self.connect:
            settings.append(("connect", "connect/endpoints", json.dumps(self.connect)))
        if "listen" in explicit and self.listen:
            settings.append(("listen", "listen/endpoints", json.dumps(self.listen)))
        if "multicast_scouting" in explicit:
            scouting = json.dumps(self.multicast_scouting)
            settings.append(("multicast_scouting", "scouting/multicast/enabled", scouting))
        if self.user is not None and self.password is not None:
            settings.append(("user", "transport/auth/usrpwd/user", json.dumps(self.user)))
            password = json.dumps(self.password)
            settings.append(("password", "transport/auth/usrpwd/password", password))
        typed = {len(settings) + k: item for k, item in enumerate(self.overrides)}
        settings += [("overrides", *split_override(item)) for item in self.overrides]
        for k, (field, path, value) in enumerate(settings):
            try:
                cfg.insert_json5(path, value)
            except zenoh.ZError as exc:
                given = typed.get(k, f"{path}={value}")
                raise ZenohConfigError(field, given, "zenoh refuses it", exc) from exc
        return cfg


class Inbox(Generic[T]):
    """A bounded queue filled from another thread (zenoh's) and drained by one asyncio task.

    `push` never blocks: beyond ``maxlen`` waiting items the oldest is shed and counted in
    ``shed``. ``received`` counts every pushed item (shed ones included), ``taken`` those handed
    to the consumer, ``wakeups`` the loop wake-ups that push scheduled: one per burst, not one
    per item. A cancelled ``get`` takes nothing, so ``asyncio.wait_for(inbox.get(), t)`` is
    safe. After `close`, queued items can still be drained; then `InboxClosed` is raised.

    Under sustained load (a take of at least ``coalesce_min`` items) the next wake-up is
    deferred by ``coalesce_delay`` seconds, so that the feeding thread runs undisturbed and the
    consumer takes big batches; light traffic is delivered at once. Waking the loop is what
    costs: each wake-up makes zenoh's callback thread and the loop contend for the GIL.

    There is no lock: deque appends and pops are atomic, and zenoh runs each subscriber's
    callback on a single thread, the only writer of ``received``. With several feeding threads
    no item or wake-up is lost, but ``received`` may miss increments. ``shed`` is derived from
    the other counters, so it is exact whenever no push is under way.
    """

    coalesce_min = 32
    coalesce_delay = 0.001

    def __init__(
        self,
        maxlen: int = 65536,
        *,
        loop: asyncio.AbstractEventLoop | None = None,
        on_close: Callable[[], None] | None = None,
    ) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self.received = 0
        self.taken = 0
        self.wakeups = 0
        self._loop = loop or asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()  # an inbox is made on its loop's thread
        # The deque sheds its oldest by itself, inside one atomic append.
        self._items: deque[T] = deque(maxlen=maxlen)
        self._wake_pending = False
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def shed(self) -> int:
        """Items dropped, oldest first, because ``maxlen`` were already waiting."""
        return max(0, self.received - self.taken - len(self._items))

    def push(self, item: T) -> None:
        """Add an item from any thread; never blocks. Ignored once the inbox is closed."""
        if self._closed:
            return
        self._items.append(item)
        self.received += 1
        # Appending before reading the flag is what makes a lost wake-up impossible: _wake
        # clears the flag before it wakes the consumer, who then looks at the deque again.
        if not self._wake_pending:
            self._wake_pending = True
            self.wakeups += 1
            # A closed loop means nobody is left to drain this inbox.
            with contextlib.suppress(RuntimeError):
                if threading.get_ident() == self._loop_thread:  # a push from the loop itself
                    self._loop.call_soon(self._wake)
                else:
                    self._loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        self._wake_pending = False
        self._ready.set()

    async def _wait(self) -> None:
        while not self._items:
            if self._closed:
                raise InboxClosed("inbox closed")
            # Cleared only when empty, on the loop's thread: a push after this point either
            # schedules a new _wake or finds one already queued behind us on the loop.
            self._ready.clear()
            await self._ready.wait()

    async def get(self) -> T:
        """The oldest item, waiting for one."""
        await self._wait()
        self.taken += 1
        return self._items.popleft()

    async def get_batch(self, max_items: int | None = None) -> list[T]:
        """Wait for at least one item, then return all waiting ones (at most ``max_items``)."""
        await self._wait()
        return self._take(max_items)

    def get_nowait_all(self) -> list[T]:
        """Everything waiting now, possibly nothing."""
        return self._take(None)

    def _take(self, max_items: int | None) -> list[T]:
        count = len(self._items) if max_items is None else min(max_items, len(self._items))
        if count >= self.coalesce_min and not self._wake_pending and not self._closed:
            # Claiming the flag silences push's wake-ups until this timer has fired.
            self._wake_pending = True
            self._loop.call_later(self.coalesce_delay, self._wake)
        self.taken += count
        popleft = self._items.popleft
        # Only this thread pops, and a push at maxlen sheds one as it adds one, so at least
        # ``count`` items stay there.
        return [popleft() for _ in range(count)]

    def __len__(self) -> int:
        return len(self._items)

    def __aiter__(self) -> AsyncIterator[T]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[T]:
        try:
            while True:
                yield await self.get()
        except InboxClosed:
            return

    def close(self) -> None:
        """Stop accepting items, undeclare what feeds this inbox, wake the waiters.

        Call it from the event loop's thread.
        """
        if self._closed:
            return
        self._closed = True
        self._ready.set()
        if self._on_close is not None:
            self._on_close()


class Received(NamedTuple):
    """A sample or a query reply, already copied out of zenoh.

    Immutable like a frozen dataclass, but built in a third of the time, which is a tenth of
    the whole per-message budget at high rates.
    """

    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class LivelinessEvent:
    """A liveliness token matching a watch appeared (alive) or went away (not alive)."""

    key: str
    alive: bool


class _ZQuery(Protocol):
    def reply(self, key_expr: str, payload: bytes, *, encoding: zenoh.Encoding) -> object: ...
    def reply_err(self, payload: bytes) -> object: ...
    def drop(self) -> object: ...


class _Undeclarable(Protocol):
    def undeclare(self) -> object: ...


E = TypeVar("E", bound=_Undeclarable)


class _Closable(Protocol):
    def close(self) -> object: ...


def zenoh_encoding(payload: bytes) -> zenoh.Encoding:
    """The Zenoh encoding a payload is published with (`protocol.encodings`)."""
    if is_json_form(payload):  # a control-plane message in its JSON form: named inside
        return _named_encoding(encoding_of(payload))
    return _zenoh_encoding(bytes(payload[:5]))


@functools.lru_cache(maxsize=256)
def _zenoh_encoding(opening: bytes) -> zenoh.Encoding:
    return zenoh.Encoding(encoding_of(opening))


@functools.lru_cache(maxsize=64)
def _named_encoding(name: str) -> zenoh.Encoding:
    return zenoh.Encoding(name)


def json_form(payload: bytes) -> tuple[bytes, zenoh.Encoding]:
    """A control-plane payload in its JSON form, with its encoding; the payload as it is if it
    is not one (a hot-path frame has no JSON form)."""
    try:
        text = as_json(payload)
    except Rejected:
        return payload, zenoh_encoding(payload)
    return text, zenoh_encoding(text)


# What our own queries attach: they read replies in the binary form (maps are large, and JSON
# would cost every part that answers and asks). A query without it (a generic tool's, zenoh's
# z_get) gets the JSON form, which it can print.
BINARY_REPLIES = b"coopsense/binary"


def _wants_json(query: zenoh.Query) -> bool:
    """Whether a query's replies go in the JSON form: if its selector says ``format=json``,
    or if it neither says ``format=binary`` nor attaches BINARY_REPLIES."""
    said = query.parameters.get("format")
    if said is not None:
        return said != "binary"
    attached = query.attachment
    return attached is None or attached.to_bytes() != BINARY_REPLIES


def _is_concrete(key: str) -> bool:
    return "*" not in key and "$" not in key


class IncomingQuery:
    """A query received by a queryable, to be answered from the asyncio side.

    A query is finalised (so the querier stops waiting) by `reply` (unless ``final=False``),
    `reply_err` or `drop`. One that is shed by a full inbox or garbage-collected unanswered is
    finalised by zenoh when its last reference goes.
    """

    __slots__ = ("_done", "_query", "_serving", "key", "parameters", "payload", "wants_json")

    def __init__(self, query: zenoh.Query, serving: str) -> None:
        self._query: _ZQuery = query
        self._serving = serving
        self._done = False
        self.key = str(query.key_expr)
        self.parameters = str(query.parameters)
        self.wants_json = _wants_json(query)
        payload = query.payload
        self.payload: bytes | None = None if payload is None else payload.to_bytes()

    def _reply_key(self, key: str | None) -> str:
        if key is not None:
            return key
        # A reply must name a concrete key, and either side of the match may be a wildcard.
        for candidate in (self._serving, self.key):
            if _is_concrete(candidate):
                return candidate
        raise ValueError(f"query {self.key!r} on {self._serving!r}: reply needs an explicit key")

    def reply(self, payload: bytes, key: str | None = None, *, final: bool = True) -> None:
        """Answer; ``final=False`` keeps the query open for more replies. A control-plane
        message goes in its JSON form (`protocol.codec.as_json`), encoded
        ``application/json;coopsense/control/<Name>/v<n>``, unless the query asks for the
        binary form (`_wants_json`)."""
        self._check_open()
        encoding = zenoh_encoding(payload)
        if self.wants_json:
            payload, encoding = json_form(payload)
        try:
            self._query.reply(self._reply_key(key), payload, encoding=encoding)
        except zenoh.ZError as exc:
            self.drop()  # a querier must not wait on a reply that will never come
            raise BusError(f"reply to {self.key!r}: {exc}") from exc
        if final:
            self.drop()

    def reply_err(self, payload: bytes) -> None:
        """Answer with an error (the querier's `Bus.get` raises `QueryError`); finalises."""
        self._check_open()
        try:
            self._query.reply_err(payload)
        except zenoh.ZError as exc:
            raise BusError(f"error reply to {self.key!r}: {exc}") from exc
        finally:
            self.drop()

    def drop(self) -> None:
        """Finalise without (further) replies; harmless if already done."""
        if not self._done:
            self._done = True
            self._query.drop()

    def _check_open(self) -> None:
        if self._done:
            raise BusError(f"query {self.key!r} is already finalised")


class QueryError(BusError):
    """At least one queryable answered `Bus.get` with an error."""

    def __init__(self, selector: str, errors: list[bytes], replies: list[Received]) -> None:
        super().__init__(
            f"query {selector!r} failed: {[e.decode(errors='replace') for e in errors]}"
        )
        self.errors = errors
        self.replies = replies


class Publisher:
    """A publisher declared once for its key and reused for every put."""

    __slots__ = ("_bus", "_put", "_zpub", "block", "bytes", "key", "published")

    def __init__(self, bus: Bus, zpub: zenoh.Publisher, key: str, *, block: bool) -> None:
        self._bus = bus
        self._zpub = zpub
        self._put = zpub.put
        self.key = key
        self.block = block
        self.published = 0  # messages
        self.bytes = 0  # payload bytes

    def put(self, payload: bytes) -> None:
        """Publish; raises `BusClosedError` once `Bus.close` has begun."""
        if self._bus.closed:
            raise BusClosedError(f"put on {self.key!r} after close")
        try:
            self._put(payload, encoding=zenoh_encoding(payload))
        except zenoh.ZError as exc:
            raise BusError(f"put on {self.key!r}: {exc}") from exc
        self.published += 1
        self.bytes += len(payload)

    @property
    def matched(self) -> bool:
        """Whether some subscriber currently matches this key."""
        return bool(self._zpub.matching_status)

    async def wait_matched(self) -> None:
        """Return once some subscriber matches; bound it with ``asyncio.timeout``."""
        loop = asyncio.get_running_loop()
        matched: asyncio.Future[None] = loop.create_future()

        def on_status(status: zenoh.MatchingStatus) -> None:
            if status.matching:
                _set_soon(loop, matched)

        listener: _Undeclarable = self._zpub.declare_matching_listener(on_status)
        try:
            # Checked after declaring the listener, so a match in between is not missed.
            if not self.matched:
                await matched
        finally:
            listener.undeclare()


class Token:
    """A declared liveliness token; `undeclare` (idempotent) makes watchers see it go."""

    def __init__(self, bus: Bus, ztoken: zenoh.LivelinessToken, key: str) -> None:
        self._bus = bus
        self._ztoken: _Undeclarable | None = ztoken
        self.key = key

    @property
    def alive(self) -> bool:
        return self._ztoken is not None and not self._bus.closed

    def undeclare(self) -> None:
        if self._ztoken is not None:
            ztoken, self._ztoken = self._ztoken, None
            self._bus._undeclare(ztoken)


class Meter:
    """Counts samples without copying them: for traffic monitoring and as a raw baseline."""

    __slots__ = ("count",)

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, _sample: zenoh.Sample) -> None:
        self.count += 1


class _Sessions:
    """Every zenoh session of this process whose close has not finished, and the closes
    under way; `at_exit` closes the rest and waits for them all before the interpreter
    finalizes (registered with atexit, which runs before it does).

    A zenoh session still open, or still closing, when the interpreter finalizes is dropped
    there, with its threads still calling into Python: a Rust panic then aborts the process
    (SIGABRT) after its work was done, and a mission's worker exits -6. `Bus.close` and
    `Router.close` give up waiting after `close_timeout` so as never to hang the event loop;
    this is where what they left is finished. Thread-safe: sessions open in worker threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        # by the session's id(), until its close has finished (a reference is kept: no id of a
        # session in them is reused)
        self.open: dict[int, _Closable] = {}
        self.closing: dict[int, threading.Thread] = {}

    def opened(self, session: _Closable) -> None:
        with self.lock:
            self.open[id(session)] = session

    def close_in_thread(
        self, session: _Closable, work: Callable[[], object], on_done: Callable[[], object]
    ) -> None:
        """Run `work` (which closes `session`) in a thread of its own, then `on_done`."""

        # A daemon thread, not asyncio.to_thread: the default executor is joined at
        # interpreter and asyncio.run() exit, so a hung zenoh close there would hang the whole
        # process; `at_exit` waits for it, a bounded time.
        def run() -> None:
            try:
                work()
            finally:
                with self.lock:
                    self.open.pop(id(session), None)
                    self.closing.pop(id(session), None)
                on_done()

        thread = threading.Thread(target=run, name="coopsense-bus-close", daemon=True)
        with self.lock:
            self.closing[id(session)] = thread
        thread.start()

    def at_exit(self, timeout: float = _EXIT_TIMEOUT) -> None:
        """Close every session still open and wait, at most `timeout` s in all, until every
        close has finished."""
        with self.lock:
            left = [s for key, s in self.open.items() if key not in self.closing]
        for session in left:
            self.close_in_thread(session, session.close, lambda: None)
        deadline = time.monotonic() + timeout
        with self.lock:
            threads = list(self.closing.values())
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))


_SESSIONS = _Sessions()
atexit.register(_SESSIONS.at_exit)


def _open_session(config: BusConfig) -> zenoh.Session:
    where = [f"connect {e}" for e in config.connect] + [f"listen {e}" for e in config.listen]
    opening = f"cannot open a zenoh {config.mode} session ({', '.join(where) or 'no endpoint'})"
    try:
        zconfig = config.to_zenoh()
    except ZenohConfigError as err:
        raise BusError(f"{opening}: {err}") from err
    try:
        session = zenoh.open(zconfig)
    except zenoh.ZError as exc:
        raise BusError(f"{opening}: {_why_not_open(zconfig, exc)}") from exc
    _SESSIONS.opened(session)
    return session


def _setting(zconfig: zenoh.Config, key: str) -> Any:
    """A setting of a zenoh config as a Python value (None when unset or unknown)."""
    try:
        return json.loads(zconfig.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def _why_not_open(zconfig: zenoh.Config, exc: zenoh.ZError) -> str:
    """Why zenoh could not open a session: for a router it could not connect to, what
    `protocol.reach` finds out of each endpoint (zenoh says the same whatever happened,
    DESIGN.md §4.4); else zenoh's own reason."""
    reason = zenoh_reason(exc)
    endpoints = _setting(zconfig, "connect/endpoints")
    if not reason.startswith("Unable to connect") or not isinstance(endpoints, list):
        return reason
    user = _setting(zconfig, "transport/auth/usrpwd/user")
    login = user if isinstance(user, str) else None
    trust = _trust(zconfig)
    found = [(str(e), why_unreachable(str(e), login, trust)) for e in endpoints]
    said = [(e, why) for e, why in found if why is not None]
    if len(found) == 1 and said:
        return said[0][1]
    return "; ".join(f"{e}: {why}" for e, why in said) or reason


def _trust(zconfig: zenoh.Config) -> Trust:
    """What a tls/ session of `zconfig` trusts (its authority, by file or inline)."""
    tls = "transport/link/tls/"
    ca, pem = _setting(zconfig, tls + "root_ca_certificate"), None
    inline = _setting(zconfig, tls + "root_ca_certificate_base64")
    if isinstance(inline, str):
        with contextlib.suppress(ValueError):
            pem = base64.b64decode(inline).decode(errors="replace")
    return Trust(
        ca_file=Path(ca) if isinstance(ca, str) else None,
        ca_pem=pem,
        verify_name=_setting(zconfig, tls + "verify_name_on_connect") is not False,
    )


def zenoh_reason(exc: BaseException) -> str:
    """Zenoh's own message in one line: without the places in its Rust sources it was raised
    at (`... at /root/.cargo/.../orchestrator.rs:447.`), its debug wrappers (`Single(...)`,
    `Str("...")`, `Json5Err(Message { msg: "...", ... })`) and a parser's drawing of where it
    stopped (only its `= expected ...` line kept)."""
    text = re.sub(r"\s+at\s+/\S+\.rs:\d+\.?", "", str(exc).strip())
    quoted = re.search(r'(?:Str\(|msg: )"((?:[^"\\]|\\.)*)"', text)
    if quoted is not None:
        text = json.loads(f'"{quoted[1]}"') if _is_json_text(quoted[1]) else quoted[1]
    drawn = re.search(r"^\s*= (.+)$", text, re.MULTILINE)
    if drawn is not None:
        text = drawn[1]
    text = re.sub(r"Single\(([^()]*)\)", r"\1", text)
    return " ".join(text.split()).rstrip("!. ")


def _is_json_text(body: str) -> bool:
    """Whether a Rust debug string's body reads as a JSON string's (the same escapes)."""
    try:
        json.loads(f'"{body}"')
    except ValueError:
        return False
    return True


def _inline(callback: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback[zenoh.Sample]:
    """A subscriber callback run on the zenoh thread that received the sample.

    zenoh-python's default runs each subscriber's callback on a Python thread of its own, fed
    by a channel: a process with twenty sensors then has some forty threads taking turns at
    the GIL for every sample, and spends as much time in the kernel switching between them as
    in our code. Our callbacks only copy the sample and append it to a deque (they never call
    zenoh or block), so they can run where the sample arrives. `indirect` is marked unstable
    in zenoh-python 1.x; where it is gone, the default is taken.
    """
    try:
        return zenoh.handlers.Callback(callback, indirect=False)
    except TypeError:  # a zenoh-python without the option
        return zenoh.handlers.Callback(callback)


def _set_soon(loop: asyncio.AbstractEventLoop, future: asyncio.Future[None]) -> None:
    """Resolve ``future`` from any thread; a no-op if it is done or the loop is gone."""

    def resolve() -> None:
        if not future.done():
            future.set_result(None)

    with contextlib.suppress(RuntimeError):
        loop.call_soon_threadsafe(resolve)


class Bus:
    """One zenoh session for the whole process, used from one event loop.

    Open with ``await Bus.open(config)`` or ``async with await Bus.open(config) as bus``.
    Every method except `open`, `get` and `close` is synchronous and quick; call them from the
    loop's thread.
    """

    close_timeout = _CLOSE_TIMEOUT

    def __init__(self, session: zenoh.Session, config: BusConfig) -> None:
        self.config = config
        self.publisher_declarations = 0
        self._session = session
        self._loop = asyncio.get_running_loop()
        self._publishers: dict[str, Publisher] = {}
        self._declared: list[_Undeclarable] = []
        self._inboxes: list[Inbox[Any]] = []
        self._query_inboxes: list[Inbox[IncomingQuery]] = []
        self._closing: asyncio.Future[None] | None = None

    @classmethod
    async def open(cls, config: BusConfig | None = None) -> Bus:
        """Open the session in a worker thread (zenoh's open blocks while it connects)."""
        config = config or BusConfig()
        session = await asyncio.to_thread(_open_session, config)
        return cls(session, config)

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @property
    def closed(self) -> bool:
        return self._closing is not None

    def routers(self) -> frozenset[str]:
        """The routers this session is connected to now (and, in peer mode, its peers), by
        zenoh id: empty while it has lost them. A client session retries its connect endpoints
        by itself (zenoh's `connect/retry`), and on reconnecting declares again its tokens,
        subscribers and queryables; a router restarted on the same endpoint has a new id. A
        router session always counts as connected (to itself)."""
        if self._closing is not None:
            return frozenset()
        info = self._session.info
        if self.config.mode == "router":
            return frozenset({str(info.zid())})
        found = {str(z) for z in info.routers_zid()}
        if self.config.mode == "peer":
            found |= {str(z) for z in info.peers_zid()}
        return frozenset(found)

    @property
    def published(self) -> dict[str, int]:
        """Messages published so far, per key (a snapshot)."""
        return {key: pub.published for key, pub in self._publishers.items()}

    @property
    def published_bytes(self) -> int:
        """Payload bytes published so far through this bus's publishers."""
        return sum(pub.bytes for pub in self._publishers.values())

    def _declare(self, what: str, declare: Callable[[], E]) -> E:
        if self._closing is not None:
            raise BusClosedError(f"{what} after close")
        try:
            entity = declare()
        except zenoh.ZError as exc:
            raise BusError(f"{what}: {exc}") from exc
        self._declared.append(entity)
        return entity

    def _undeclare(self, entity: _Undeclarable) -> None:
        # After close the session has undeclared everything already.
        if entity in self._declared:
            self._declared.remove(entity)
            entity.undeclare()

    def _feed(self, inbox: Inbox[Any], what: str, declare: Callable[[], _Undeclarable]) -> None:
        entity = self._declare(what, declare)
        before = inbox._on_close
        if before is None:
            inbox._on_close = lambda: self._undeclare(entity)
            self._inboxes.append(inbox)
        else:  # one inbox fed by several subscriptions: closing it undeclares them all

            def undeclare_all() -> None:
                before()
                self._undeclare(entity)

            inbox._on_close = undeclare_all

    def publisher(self, key: str, *, block: bool = False) -> Publisher:
        """The publisher for ``key``, declared on first use and cached.

        ``block=True`` makes a full transmit queue block the caller instead of dropping.
        """
        pub = self._publishers.get(key)
        if pub is None:
            congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            zpub = self._declare(
                f"declare publisher {key!r}",
                lambda: self._session.declare_publisher(key, congestion_control=congestion),
            )
            pub = Publisher(self, zpub, key, block=block)
            self._publishers[key] = pub
            self.publisher_declarations += 1
        elif pub.block != block:
            raise ValueError(f"publisher {key!r} already declared with block={pub.block}")
        return pub

    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key`` through its cached publisher."""
        (self._publishers.get(key) or self.publisher(key)).put(payload)

    def subscribe(
        self, keyexpr: str, maxlen: int = 65536, *, into: Inbox[Received] | None = None
    ) -> Inbox[Received]:
        """Samples on ``keyexpr``; closing the inbox undeclares the subscriber.

        With ``into``, the samples go to an inbox this bus made for another subscription, so
        one task can wait on several key expressions at once (``maxlen`` is then ignored).
        """
        inbox: Inbox[Received] = into if into is not None else Inbox(maxlen, loop=self._loop)
        push, new = inbox.push, tuple.__new__  # tuple.__new__ skips NamedTuple's Python __new__

        if _is_concrete(keyexpr):
            # Every sample carries this very key: spare converting it per message.

            def on_sample(sample: zenoh.Sample) -> None:
                push(new(Received, (keyexpr, sample.payload.to_bytes())))

        else:

            def on_sample(sample: zenoh.Sample) -> None:
                push(new(Received, (str(sample.key_expr), sample.payload.to_bytes())))

        self._feed(
            inbox,
            f"subscribe {keyexpr!r}",
            lambda: self._session.declare_subscriber(keyexpr, _inline(on_sample)),
        )
        return inbox

    def meter(self, keyexpr: str) -> Meter:
        """A subscriber that only counts samples on ``keyexpr``; it lives until close."""
        meter = Meter()
        self._declare(
            f"meter {keyexpr!r}",
            lambda: self._session.declare_subscriber(keyexpr, _inline(meter)),
        )
        return meter

    def queryable(
        self, keyexpr: str, maxlen: int = 1024, *, complete: bool = False
    ) -> Inbox[IncomingQuery]:
        """Queries on ``keyexpr``, each to be answered with `IncomingQuery.reply`."""
        inbox: Inbox[IncomingQuery] = Inbox(maxlen, loop=self._loop)
        push = inbox.push

        def on_query(query: zenoh.Query) -> None:
            push(IncomingQuery(query, keyexpr))

        self._feed(
            inbox,
            f"queryable {keyexpr!r}",
            lambda: self._session.declare_queryable(keyexpr, on_query, complete=complete),
        )
        self._query_inboxes.append(inbox)
        return inbox

    async def get(
        self,
        selector: str,
        timeout: float,  # noqa: ASYNC109 (zenoh's own query timeout, which finalises the query)
        payload: bytes | None = None,
    ) -> list[Received]:
        """Query ``selector``; the replies that arrived within ``timeout`` seconds, in the
        binary form unless the selector says ``format=json`` (`BINARY_REPLIES`).

        An empty list means nobody answered in time: zenoh's own "Timeout" error is not raised.
        Raises `QueryError` if a queryable replied with an error. Zenoh consolidates replies on
        the same key (the latest wins).
        """
        if self._closing is not None:
            raise BusClosedError(f"get {selector!r} after close")
        loop = self._loop
        finished: asyncio.Future[None] = loop.create_future()
        replies: list[Received] = []
        errors: list[bytes] = []

        def on_reply(reply: zenoh.Reply) -> None:
            sample, error = reply.ok, reply.err
            if sample is not None:
                replies.append(Received(str(sample.key_expr), sample.payload.to_bytes()))
            elif error is not None:
                message = error.payload.to_bytes()
                # Zenoh reports a timeout as this error, from no replier or from the queryable's
                # side; a queryable replying exactly b"Timeout" is taken for one too.
                if message != b"Timeout":
                    errors.append(message)

        def on_finalised() -> None:
            # Zenoh calls this once the query is finalised, after the last reply callback.
            _set_soon(loop, finished)

        try:
            self._session.get(
                selector,
                zenoh.handlers.Callback(on_reply, on_finalised),
                timeout=timeout,
                payload=payload,
                attachment=BINARY_REPLIES,
            )
        except zenoh.ZError as exc:
            raise BusError(f"get {selector!r}: {exc}") from exc
        # Zenoh enforces the timeout; the margin only guards against a finaliser that never runs.
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(finished, timeout + 1.0)
        if errors:
            raise QueryError(selector, list(errors), list(replies))
        return list(replies)

    def token(self, key: str) -> Token:
        """Declare a liveliness token on ``key``; it goes at `Token.undeclare` or close."""
        ztoken = self._declare(
            f"liveliness token {key!r}", lambda: self._session.liveliness().declare_token(key)
        )
        return Token(self, ztoken, key)

    def watch_liveliness(
        self, keyexpr: str, history: bool = True, maxlen: int = 4096
    ) -> Inbox[LivelinessEvent]:
        """Tokens on ``keyexpr`` appearing and going; ``history`` also reports current ones."""
        inbox: Inbox[LivelinessEvent] = Inbox(maxlen, loop=self._loop)
        push = inbox.push
        put_kind = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            push(LivelinessEvent(str(sample.key_expr), sample.kind == put_kind))

        self._feed(
            inbox,
            f"watch liveliness {keyexpr!r}",
            lambda: self._session.liveliness().declare_subscriber(
                keyexpr, on_sample, history=history
            ),
        )
        return inbox

    async def close(self) -> None:
        """Undeclare everything and close the session, waiting at most ``close_timeout`` s.

        Idempotent. Queued queries are finalised so that their queriers stop waiting.
        """
        if self._closing is None:
            closing: asyncio.Future[None] = self._loop.create_future()
            self._closing = closing
            for inbox in self._inboxes:
                inbox._on_close = None  # everything is undeclared below, off the loop's thread
                inbox.close()
            for queries in self._query_inboxes:
                for query in queries.get_nowait_all():
                    query.drop()
            entities, self._declared = self._declared, []
            session: _Closable = self._session

            def work() -> None:
                for entity in reversed(entities):
                    entity.undeclare()
                session.close()

            _SESSIONS.close_in_thread(session, work, lambda: _set_soon(self._loop, closing))
        with contextlib.suppress(TimeoutError):
            # Never hang the loop: a slow close is left to its thread, which the process
            # waits for at its exit (`_Sessions.at_exit`).
            await asyncio.wait_for(asyncio.shield(self._closing), self.close_timeout)


class Router:
    """A router-mode session held open without an event loop: the embedded router.

    ``Router()`` listens on a fresh loopback TCP port with multicast scouting off.
    """

    def __init__(self, config: BusConfig | None = None) -> None:
        # Nothing to scout for on explicit endpoints: skip zenoh's 500 ms scouting delay.
        self.config = config or BusConfig(
            mode="router", listen=[free_tcp_endpoint()], overrides=["scouting/delay=0"]
        )
        if self.config.mode != "router":
            raise ValueError(f"a Router needs mode='router', got {self.config.mode!r}")
        self._session: _Closable | None = _open_session(self.config)

    @property
    def endpoint(self) -> str:
        """The first listen endpoint, the one clients should connect to."""
        if not self.config.listen:
            raise ValueError("this router has no explicit listen endpoint")
        return self.config.listen[0]

    def close(self, timeout: float = _CLOSE_TIMEOUT) -> None:
        """Close, waiting at most ``timeout`` seconds; idempotent."""
        if self._session is not None:
            session, self._session = self._session, None
            finished = threading.Event()
            _SESSIONS.close_in_thread(session, session.close, finished.set)
            finished.wait(timeout)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
