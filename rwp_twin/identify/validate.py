"""Open-loop prediction of a log by a fitted model: what ``--validate`` reports.

Each log is simulated from its first sample (angles as measured, velocities
from the smoothed derivatives) with its recorded current, on its own time
stamps; nothing of the measured response after the first sample is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rwp_twin.identify.fit import Prepared
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import Lumped


def predict(log: Log, lumped: Lumped, lag: float | None = None) -> dict[str, Any]:
    """Predicted θ and wheel angle (relative to the start) of ``log`` and their RMS errors [rad].

    ``lag`` [s] is a fitted torque lag (a structure with ``lag``), None for none.

    Keys: file, kind, t [s], theta [rad], wheel_angle [rad], theta_rms, wheel_rms.
    """
    p = lumped.vector() if lag is None else np.append(lumped.vector(), lag)
    x = Prepared.of(log).simulate(p)
    theta, wheel = x[:, 0], x[:, 2]
    return {
        "file": log.file,
        "kind": log.kind,
        "t": log.t,
        "theta": theta,
        "wheel_angle": wheel - wheel[0],
        "theta_rms": float(np.sqrt(np.mean((theta - log.theta) ** 2))),
        "wheel_rms": float(np.sqrt(np.mean((wheel - log.wheel) ** 2))),
    }
