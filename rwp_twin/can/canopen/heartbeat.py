"""The consumer heartbeat entry 0x1016:01: the one number that arms a CANopen drive's watchdog.

CiA 301 packs it as UNSIGNED32: bits 16–23 the node id whose heartbeat the
drive watches, bits 0–15 the consumer heartbeat time in ms; a time of 0 (or
node 0) switches the consumer off. A time of more than 65 535 ms does not fit:
packed unchecked it runs into the node id field, so 65.536 s became "node 127
+ 1, time 0" (off) and 100 s with node 2 "node 3, 34 464 ms" (a node nobody
is). Both directions are here so that host and emulator pack and read it alike,
and the packing refuses what does not fit instead of wrapping. No heavy
imports: rig files are checked with these bounds.
"""

from __future__ import annotations

import math

HOST_NODE_IDS = range(1, 128)
"""Node ids a CANopen heartbeat producer may have (CiA 301: 1..127)."""
CONSUMER_TIME_MAX_MS = 0xFFFF
"""Largest consumer heartbeat time the 16-bit field holds [ms] (65.535 s)."""
CONSUMER_TIME_MIN = 1e-3
"""Shortest consumer heartbeat time other than off [s]: the field counts whole ms."""


def consumer_time_ms(timeout: float) -> int:
    """``timeout`` [s] as the field's whole ms (0 = off); ValueError if it does not fit.

    A positive time below half a millisecond is 1 ms, not 0: rounding a watchdog
    to "off" is the failure this module exists to prevent.
    """
    if not math.isfinite(timeout) or timeout < 0:
        raise ValueError(f"consumer heartbeat time must be finite and >= 0 s, got {timeout!r}")
    if timeout == 0:
        return 0
    ms = max(round(timeout * 1e3), 1)
    if ms > CONSUMER_TIME_MAX_MS:
        raise ValueError(
            f"consumer heartbeat time {timeout:g} s does not fit 0x1016 "
            f"(at most {CONSUMER_TIME_MAX_MS / 1e3:g} s)"
        )
    return ms


def consumer_heartbeat(host_node: int, timeout: float) -> int:
    """0x1016:01 for a drive that watches node ``host_node`` with ``timeout`` [s] (0 = off).

    Raises ValueError for a node outside 1..127 or a time that does not fit;
    a time of 0 gives 0 (consumer off) whatever the node.
    """
    ms = consumer_time_ms(timeout)
    if ms == 0:
        return 0
    if isinstance(host_node, bool) or host_node not in HOST_NODE_IDS:
        raise ValueError(f"host node id must be in 1..127, got {host_node!r}")
    return host_node << 16 | ms


def consumer_fields(entry: int) -> tuple[int, int]:
    """(node id, time [ms]) packed in a 0x1016 sub-entry; time 0 means off."""
    return (entry >> 16) & 0xFF, entry & 0xFFFF
