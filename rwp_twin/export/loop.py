"""A closed loop on the twin's simulated plant with the exported C as the whole loop step.

``rwp-twin simulate --controller c:DIR``: the plant, its sensors and the kicks are the
ones :func:`rwp_twin.sim.runner.simulate` sets up; each sample the reading goes to the C
(through ctypes, the reading's time as both its stamp and the loop clock), and the plant
holds what the C returns. The result is a :class:`~rwp_twin.sim.runner.Trajectory`, so
the summary and the JSON are simulate's own.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin.control.layout import MODE_BALANCE
from rwp_twin.errors import UserError
from rwp_twin.estimators import ESTIMATOR_NAMES
from rwp_twin.export.build import CController, ExportInfo, build_host, export_info
from rwp_twin.params import Params
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.runner import Trajectory

PREFIX = "c:"
"""``--controller c:DIR``."""


def controller_folder(text: str, option: str = "--controller") -> Path:
    """The export folder of ``--controller c:DIR``; a UserError for anything else."""
    if not text.startswith(PREFIX) or len(text) == len(PREFIX):
        raise UserError(f"{option}: expected c:DIR (an export's folder), got {text!r}")
    folder = Path(text[len(PREFIX):])
    if not folder.is_dir():
        raise UserError(f"{option} {text[len(PREFIX):]}: {folder} is not a folder")
    export_info(folder)
    return folder


def simulate_c(
    folder: Path,
    params: Params,
    *,
    rate: float,
    duration: float,
    theta0: float = 0.0,
    theta_dot0: float = 0.0,
    wheel_speed0: float = 0.0,
    kicks: Sequence[tuple[float, float]] = (),
    **plant_options: Any,
) -> tuple[Trajectory, ExportInfo]:
    """Run the export in ``folder`` for ``duration`` [s] at ``rate`` [Hz] (the export's own)."""
    info = export_info(folder)
    if rate != info.rate:
        raise UserError(
            f"--controller c:{folder}: the export runs at {info.rate:g} Hz, not --rate {rate:g}"
        )
    dt = 1.0 / rate
    steps = max(1, round(duration * rate))
    with tempfile.TemporaryDirectory(prefix="rwp-c-loop-") as scratch:
        c = CController(build_host(folder, Path(scratch)), info.real)
        plant = SimulatedPlant(params, **plant_options)
        plant.reset(theta0=theta0, theta_dot0=theta_dot0, wheel_speed0=wheel_speed0)
        times = np.arange(steps) * dt
        pending = sorted((int(np.argmin(np.abs(times - t))), impulse) for t, impulse in kicks)
        rec_t, rec_state = np.empty(steps), np.empty((steps, 5))
        rec_y, rec_est = np.empty((steps, 2)), np.empty((steps, 4))
        rec_cmd, rec_cur = np.empty(steps), np.empty(steps)
        rec_mode = np.empty(steps, dtype=np.int64)
        balance_start, previous_mode = math.nan, -1
        c.arm()
        for k in range(steps):
            while pending and pending[0][0] == k:
                plant.kick(pending.pop(0)[1])
            rec_t[k] = plant.time
            rec_state[k] = plant.state
            y_theta, y_wheel, taken = plant.reading()
            rec_y[k] = (y_theta, y_wheel)
            command = c.step_at(taken, taken, y_theta, y_wheel)
            rec_est[k] = c.estimate
            rec_cmd[k] = command
            mode = c.mode
            if mode == MODE_BALANCE and previous_mode != MODE_BALANCE:
                balance_start = taken
            previous_mode = rec_mode[k] = mode
            plant.advance(command, dt)
            rec_cur[k] = plant.applied_current
    trajectory = Trajectory(
        t=rec_t, state=rec_state, measurement=rec_y, estimate=rec_est, command=rec_cmd,
        current=rec_cur, bias=params.sensors.pendulum_bias,
        estimator_kind=ESTIMATOR_NAMES[info.estimator], mode=rec_mode,
        balance_start=balance_start,
    )
    return trajectory, info


class FirmwareStep:
    """The export in ``folder`` compiled for the host, as the emulated rig's own loop step
    (``rwp-twin emulate --firmware DIR``, :class:`rwp_twin.can.emulator_core.Firmware`)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.info = export_info(folder)
        self.period = 1.0 / self.info.rate
        """The export's sample period [s]."""
        self.steps = 0
        with tempfile.TemporaryDirectory(prefix="rwp-firmware-") as scratch:
            # Loaded before the folder goes: the mapping outlives the file.
            self.c = CController(build_host(folder, Path(scratch)), self.info.real)

    def arm(self) -> None:
        """Arm at the next step if its reading is safe."""
        self.c.arm()

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """One step of the C; the current [A]."""
        self.steps += 1
        return self.c.step_at(now, t, theta, wheel_angle)

    def summary(self) -> dict[str, Any]:
        """What the firmware did, for the emulator's summary."""
        from rwp_twin.control.layout import MODE_NAMES

        return {
            "folder": str(self.folder),
            "estimator": self.info.estimator,
            "rate_hz": self.info.rate,
            "steps": self.steps,
            "mode": MODE_NAMES[self.c.mode],
            "armed": self.c.armed,
            "trip": self.c.trip,
        }
