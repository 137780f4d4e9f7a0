"""Helpers for the identification tests: recordings written from given signals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.runtime.recorder import recording_meta
from rwp_twin.runtime.telemetry import COLUMN_NAMES, TELEMETRY_COLUMNS


def write_recording(path: Path, t: np.ndarray, current: np.ndarray, wheel: np.ndarray,
                    theta: np.ndarray, measured: bool = True) -> Path:
    """A recording directory as `rwp-twin run --record` writes it, from given signals."""
    path.mkdir()
    (path / "meta.json").write_text(json.dumps(recording_meta(test=True)))
    rows = np.full((len(t), len(TELEMETRY_COLUMNS)), np.nan)
    index = {name: i for i, name in enumerate(COLUMN_NAMES)}
    rows[:, index["tick"]] = np.arange(len(t))
    rows[:, index["t"]] = t
    rows[:, index["current_command"]] = current
    if measured:
        rows[:, index["current_measured"]] = current
    rows[:, index["wheel_angle_measured"]] = wheel
    rows[:, index["theta_measured"]] = theta
    header = ",".join(c.name if c.unit in ("", "1") else f"{c.name} [{c.unit}]"
                      for c in TELEMETRY_COLUMNS)
    np.savetxt(path / "telemetry.csv", rows, fmt="%.12g", delimiter=",", header=header,
               comments="")
    (path / "events.jsonl").write_text('{"kind": "recording", "what": "end"}\n')
    return path


@pytest.fixture
def no_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fit and the estimators fail the test when reached: checks come before work."""
    from rwp_twin.identify import fit as fit_module

    def reached(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("the work started before the outputs were checked")

    monkeypatch.setattr(fit_module, "fit", reached)
    monkeypatch.setattr("rwp_twin.identify.offline.run_estimator", reached)
