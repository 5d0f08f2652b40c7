"""The speed paths of the lockstep hot path give the verdicts and the numbers of the plain ones.

- the decoder hands out one message per distinct broadcast frame (`Message.SHARED`);
- the cheaper array checks (`_ids_in`, `_increasing`, `_all_finite`, the header parser);
- the sensor node's paper-filter gather by beacon positions (vs the general search), and its
  own cell graph (vs `build_cell_graph` over it and its neighbours).
"""

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.cellgraph import build_cell_graph, local_cell_graph
from agents.node import SensorNode, _TickState
from protocol import codec
from protocol.codec import DEFAULT_LIMITS, Limits, decode, encode
from protocol.inbound import RejectLog, accept
from protocol.messages import (
    Beacon,
    Context,
    Message,
    Rejected,
    RoundFrame,
    TickMsg,
    _all_finite,
    _increasing,
    f64,
    i32,
)
from protocol.scenario import Scenario
from tests.lockstep_inprocess import run_lockstep_inprocess
from tests.protocol.test_codec import round_frame

CTX = Context(n_sensors=20, n_cells=625, dims=2)


def reason(data: bytes, limits: Limits = DEFAULT_LIMITS) -> str | None:
    log = RejectLog("test")
    msg = accept(data, RoundFrame, CTX, log, limits=limits)
    if msg is not None:
        return None
    [(why, _)] = log.counts.items()
    return why


# -- the shared-frame cache --------------------------------------------------------------------


def test_equal_bytes_of_a_broadcast_frame_decode_to_one_immutable_message() -> None:
    data = encode(round_frame(tick=101))
    first = decode(data, RoundFrame)
    again = decode(bytes(bytearray(data)), (Beacon, RoundFrame))  # equal bytes, another object
    assert again is first
    for name in RoundFrame.ARRAYS:
        assert not getattr(first, name).flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        first.ratio_state[0, 0] = 5.0


def test_the_cache_is_bypassed_by_other_limits_and_unicast_messages() -> None:
    data = encode(round_frame(tick=102))
    cached = decode(data, RoundFrame)
    fresh = decode(data, RoundFrame, Limits())  # equal to the default, but not it
    assert fresh is not cached
    assert encode(fresh) == data
    tick = encode(
        TickMsg(
            sensor=1,
            tick=2,
            q=f64([0, 0]),
            p=f64([0, 0]),
            cells=i32([4]),
            values=f64([1.0]),
            variances=f64([0.3]),
        )
    )
    assert decode(tick, TickMsg) is not decode(tick, TickMsg)


def test_a_cached_frame_is_still_refused_where_it_is_not_expected() -> None:
    data = encode(round_frame(tick=103))
    decode(data, RoundFrame)
    with pytest.raises(Rejected, match="unexpected-kind"):
        decode(data, Beacon)
    with pytest.raises(Rejected, match="oversized"):
        decode(data, RoundFrame, Limits(max_frame_bytes=100))
    # the checks that depend on the receiver are made per delivery, cached or not
    log = RejectLog("t")
    assert accept(data, RoundFrame, CTX, log, sender=4) is None
    assert accept(data, RoundFrame, Context(3, 625, 2), log) is None
    assert dict(log.counts) == {"impersonation": 1, "out-of-range": 1}


def test_rejections_are_not_cached_and_the_cache_is_bounded() -> None:
    bad = bytearray(encode(round_frame(tick=104)))
    bad[-8:] = struct.pack("<d", float("nan"))
    for _ in range(2):
        assert reason(bytes(bad)) == "non-finite"
    for t in range(codec._SHARED_CACHE_SIZE + 50):
        decode(encode(round_frame(tick=1000 + t)), RoundFrame)
    assert len(codec._shared) <= codec._SHARED_CACHE_SIZE


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255))
def test_a_flipped_byte_gets_the_verdict_it_gets_without_the_cache(pos: int, value: int) -> None:
    good = bytearray(encode(round_frame(tick=105)))
    decode(bytes(good), RoundFrame)  # the original is in the cache
    good[pos % len(good)] = value
    assert reason(bytes(good)) == reason(bytes(good), Limits())


# -- cheaper checks, same verdicts ------------------------------------------------------------


def _ids_in_by_min_max(ids: np.ndarray, bound: int) -> bool:
    return not (ids.size and (ids.min() < 0 or ids.max() >= bound))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(-(2**31), 2**31 - 1), max_size=20),
    st.sampled_from([0, 1, 20, 625, 2**31 - 1, 2**31]),
    st.sampled_from(["<i4", "<i8"]),
)
def test_ids_in_says_what_min_and_max_say(values: list[int], bound: int, dtype: str) -> None:
    ids = np.array(values, dtype=dtype)
    if _ids_in_by_min_max(ids, bound):
        Message._ids_in("ids", ids, bound)
    else:
        with pytest.raises(Rejected, match="out-of-range"):
            Message._ids_in("ids", ids, bound)
    for v in values[:3]:  # the scalar path
        try:
            Message._ids_in("id", v, bound)
            ok = True
        except Rejected:
            ok = False
        assert ok == (0 <= v < bound)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-(2**31), 2**31 - 1), max_size=8))
def test_increasing_says_what_np_diff_says(values: list[int]) -> None:
    """Steps are taken in the array's dtype, as np.diff takes them (int32 steps may wrap)."""
    cells = np.array(values, dtype="<i4")
    expect = not (len(cells) > 1 and not (np.diff(cells) > 0).all())
    try:
        _increasing("cells", cells)
        ok = True
    except ValueError:
        ok = False
    assert ok == expect


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([1.7e308, -1.7e308]),  # finite values whose sum overflows
        ),
        max_size=12,
    )
)
def test_all_finite_says_what_isfinite_says(values: list[float]) -> None:
    a = np.array(values, dtype="<f8")
    assert _all_finite(a) == bool(np.isfinite(a).all())
    assert _all_finite(a.reshape(-1, 1)) == bool(np.isfinite(a).all())


def test_the_header_parser_reads_what_json_loads_reads() -> None:
    data = encode(round_frame(tick=106))
    hlen = codec._HEAD.unpack_from(data)[-1]
    raw = data[codec._HEAD.size : codec._HEAD.size + hlen]
    fields, _ = codec._parse_header(raw, RoundFrame, DEFAULT_LIMITS)
    assert fields == json.loads(raw)["s"]
    # a header in another encoding that json.loads(bytes) accepts is still accepted
    utf16 = json.dumps(json.loads(raw)).encode("utf-16")
    fields16, _ = codec._parse_header(utf16, RoundFrame, DEFAULT_LIMITS)
    assert fields16 == fields


# -- the node's paper gather ------------------------------------------------------------------


@pytest.mark.parametrize("loss", [{"model": "none"}, {"model": "bernoulli", "p": 0.3}])
def test_the_paper_gather_by_beacon_positions_equals_the_search(
    loss: dict[str, object], monkeypatch: pytest.MonkeyPatch
) -> None:
    fast = SensorNode._paper_round
    calls = []

    def both(self: SensorNode, st: _TickState, frames: list[RoundFrame], rows: list[int]) -> None:
        before = st.paper.state.copy()
        SensorNode._paper_round_by_search(self, st, frames)
        by_search = st.paper.state
        st.paper.state = before
        fast(self, st, frames, rows)
        assert np.array_equal(st.paper.state, by_search)
        calls.append(len(frames) < len(st.neighbours))

    monkeypatch.setattr(SensorNode, "_paper_round", both)
    sc = Scenario.model_validate({"seed": 4, "sensors": {"count": 9}, "radio": {"loss": loss}})
    run_lockstep_inprocess(sc, 12)
    assert calls
    assert any(calls) == (loss["model"] != "none")  # lost frames took the partial path


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 6),
    st.lists(st.sets(st.integers(0, 30), max_size=12), min_size=0, max_size=6),
    st.sets(st.integers(0, 30), max_size=12),
)
def test_a_nodes_own_cell_graph_is_the_general_one_seen_from_it(
    me: int, nbr_sets: list[set[int]], own: set[int]
) -> None:
    nbrs = [i for i in range(7) if i != me][: len(nbr_sets)]
    cells = {i: np.array(sorted(c), dtype=np.int64) for i, c in zip(nbrs, nbr_sets, strict=False)}
    cells[me] = np.array(sorted(own), dtype=np.int64)
    sensors = sorted(cells)
    entry_sensor = np.concatenate([np.full(len(cells[i]), i) for i in sensors]).astype(np.int64)
    entry_cell = np.concatenate([cells[i] for i in sensors]).astype(np.int64)
    link_src = np.array(nbrs, dtype=np.int64)
    g = build_cell_graph(link_src, np.full(len(nbrs), me, dtype=np.int64), entry_sensor, entry_cell)
    mine = int(np.searchsorted(entry_sensor, me))
    local = local_cell_graph(cells[me].astype(np.int32), [cells[i].astype(np.int32) for i in nbrs])
    assert np.array_equal(local.dst, g.dst - mine)
    assert np.array_equal(local.degree, g.degree[mine : mine + len(cells[me])])
    assert np.array_equal(link_src[local.row], entry_sensor[g.src])
    nbr_cells = np.concatenate([cells[i] for i in nbrs]) if nbrs else np.zeros(0, np.int64)
    assert np.array_equal(nbr_cells[local.pos], entry_cell[g.src])
