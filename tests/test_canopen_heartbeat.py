"""0x1016:01, the consumer heartbeat entry: packed exactly, or refused; never wrapped to "off".

K1 of the second hostile test: 65.536 s packed as ``127 << 16 | 65536`` is 0x007F0000
(time 0 = the drive's watchdog off), 100 s with node 2 became "node 3, 34 464 ms".
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwp_twin.can.canopen.heartbeat import (
    CONSUMER_TIME_MAX_MS,
    HOST_NODE_IDS,
    consumer_fields,
    consumer_heartbeat,
    consumer_time_ms,
)

nodes = st.integers(HOST_NODE_IDS.start, HOST_NODE_IDS.stop - 1)
times_ms = st.integers(1, CONSUMER_TIME_MAX_MS)


@settings(max_examples=500, deadline=None)
@given(node=nodes, ms=times_ms)
def test_every_node_and_whole_ms_time_round_trips(node: int, ms: int) -> None:
    entry = consumer_heartbeat(node, ms / 1e3)
    assert consumer_fields(entry) == (node, ms)
    assert 0 < entry <= 0x00FF_FFFF  # bits 24-31 reserved, stay clear


@settings(max_examples=300, deadline=None)
@given(node=nodes, timeout=st.floats(1e-9, CONSUMER_TIME_MAX_MS / 1e3 + 0.0004999))
def test_a_positive_time_is_never_off_and_within_half_a_ms(node: int, timeout: float) -> None:
    got_node, ms = consumer_fields(consumer_heartbeat(node, timeout))
    assert got_node == node and ms >= 1
    assert abs(ms - max(timeout * 1e3, 1.0)) <= 0.5 + 1e-9


@settings(max_examples=300, deadline=None)
@given(node=nodes, timeout=st.floats(CONSUMER_TIME_MAX_MS / 1e3 + 0.0005, 1e300))
def test_a_time_the_field_cannot_hold_is_refused(node: int, timeout: float) -> None:
    with pytest.raises(ValueError, match="does not fit 0x1016"):
        consumer_heartbeat(node, timeout)


@pytest.mark.parametrize("node", [0, 128, -1, 255, 256, True])
def test_a_node_that_is_not_a_heartbeat_producer_is_refused(node: int) -> None:
    with pytest.raises(ValueError, match="host node id"):
        consumer_heartbeat(node, 0.05)


@pytest.mark.parametrize(
    ("node", "timeout", "fields"),
    [
        (127, 65.535, (127, 65535)),  # the largest that fits
        (127, 0.001, (127, 1)),
        (1, 0.0004, (1, 1)),  # rounds up to 1 ms, never down to "off"
        (2, 0.05, (2, 50)),
        (127, 0.0, (0, 0)),  # off is only ever asked for
    ],
)
def test_edges(node: int, timeout: float, fields: tuple[int, int]) -> None:
    assert consumer_fields(consumer_heartbeat(node, timeout)) == fields


@pytest.mark.parametrize(("node", "timeout"), [(127, 65.536), (127, 100.0), (2, 100.0)])
def test_the_probe_values_no_longer_wrap(node: int, timeout: float) -> None:
    with pytest.raises(ValueError, match="does not fit"):
        consumer_heartbeat(node, timeout)


@pytest.mark.parametrize("timeout", [math.nan, math.inf, -0.001])
def test_a_time_that_is_no_time_is_refused(timeout: float) -> None:
    with pytest.raises(ValueError, match="finite and >= 0"):
        consumer_time_ms(timeout)
