"""Rig files for tests whose subject is not the rig's timing.

The shipped emulated rigs carry a quiet machine's limits (a 20 ms stale limit, a
50 ms drive watchdog, a 350 ms heartbeat timeout): right for a rig, and what
``rwp-twin bench loop`` measures. A test that checks what a run records, which
parameters it takes or how the dashboard shows it would, with those limits, test
this shared 2-core machine instead: CI saw a single stall stop a 1 s run with
"WATCHDOG_TIMER_EXPIRED" (the drive's watchdog doing its job). Such tests take
the slack below; the tests of the limits themselves keep the shipped values.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable

from rwp_twin.can.rig import Rig

#: A loaded machine's time limits [s], by rig-file key.
SLACK: dict[str, float] = {
    "stale_limit": 0.5,
    "heartbeat_timeout": 2.0,
    "startup_timeout": 10.0,
    "watchdog_timeout": 0.5,
}


def with_slack(text: str, keep: Iterable[str] = ()) -> str:
    """A rig file's ``text`` with :data:`SLACK`'s limits, except the keys in ``keep``."""
    kept = set(keep)
    unknown = kept - set(SLACK)
    assert not unknown, f"keep: not a slackened key: {sorted(unknown)}"
    for key, value in SLACK.items():
        if key in kept:
            continue
        text, count = re.subn(rf"(?m)^{key}\s*=\s*\S+$", f"{key} = {value!r}", text)
        assert count == 1, f"the rig file has {count} lines setting {key}, expected one"
    return text


def rig_with_slack(rig: Rig, keep: Iterable[str] = ()) -> Rig:
    """``rig`` with :data:`SLACK`'s limits, except the keys in ``keep``."""
    kept = set(keep)
    safety = {k: v for k, v in SLACK.items() if k != "watchdog_timeout" and k not in kept}
    wheel = rig.wheel
    if "watchdog_timeout" not in kept:
        wheel = dataclasses.replace(wheel, watchdog_timeout=SLACK["watchdog_timeout"])
    return dataclasses.replace(rig, wheel=wheel, safety=dataclasses.replace(rig.safety, **safety))


def on_virtual_bus(text: str, channel: str) -> str:
    """A udp_multicast rig file's ``text`` moved onto python-can's in-process virtual bus."""
    for old, new in (('interface = "udp_multicast"', 'interface = "virtual"'),
                     ('channel = "239.74.163.2"', f'channel = "{channel}"'),
                     ("[bus.options]\nport = 43113\n", "")):  # fmt: skip
        assert old in text, f"not the shipped emulated rig: no {old!r}"
        text = text.replace(old, new)
    return text
