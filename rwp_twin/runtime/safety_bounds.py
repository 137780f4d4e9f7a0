"""The largest safety limits a loop may be given: one bound per quantity, shared by the
command line, the rig files and the supervisor.

Kept apart from :mod:`rwp_twin.runtime.supervisor` (which loads the plant) so that reading a
rig file or parsing options costs no compiled code.
"""

from __future__ import annotations

MAX_WHEEL_SPEED_LIMIT = 2000.0
"""Highest wheel-speed trip accepted [rad/s] (≈ 19 000 rpm, above the no-load speed of any
motor a rig of this size carries): a trip beyond it is a trip that never fires."""
MAX_STALE_LIMIT = 1.0
"""Oldest measurement a loop may be told to act on [s], the same bound for a rig file's
``[safety] stale_limit`` and for ``--stale-limit``. Balancing wants far less (the upright
pendulum's time constant 1/√a1 is ≈ 0.14 s; the shipped rigs use 20 ms), but a hanging
pendulum under an identification experiment is stable, and a loaded test machine stalls for
up to half a second: past 1 s (seven time constants) a reading says nothing of where an
upright pendulum is now, and a longer cut-off guards nothing."""
