"""``rwp-twin estimate``: estimators run offline over measured logs on the measured time
between samples, against smoothed finite-difference references."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.estimators import make_estimator
from rwp_twin.identify.logs import Log
from rwp_twin.identify.offline import compare, run_estimator
from rwp_twin.params import rig

DATA = Path(__file__).parent / "data" / "rig-2018"


def test_uneven_steps_are_used_as_measured():
    # Steps alternating 0.2 ms and 2 ms: with one nominal step the estimated speed
    # would be off by the ratio of the true to the nominal step on every sample.
    t = np.cumsum(np.tile([2e-4, 2e-3], 2000))
    t -= t[0]
    theta = -math.pi + 0.3 * np.sin(3.0 * t)
    wheel = 20.0 * t
    log = Log("synthetic", t, np.zeros_like(t), wheel, theta)
    estimator = make_estimator("finite-difference", rig(), 1.1e-3, pendulum_cutoff_hz=40.0,
                               wheel_cutoff_hz=40.0)
    estimates = run_estimator(log, estimator)
    after = t > 1.0
    # A 40 Hz first-order low-pass lags a 3 rad/s swing by 3/(2π·40) rad of phase: the
    # error bound is the derivative's amplitude times that phase, 0.9·0.012 rad/s.
    error = estimates[after, 1] - 0.9 * np.cos(3.0 * t[after])
    assert np.max(np.abs(error)) < 0.02
    assert np.max(np.abs(estimates[after, 2] - 20.0)) < 1e-6  # a ramp is differentiated exactly


def test_homd_on_the_real_chirp_tracks_the_smoothed_speed():
    from rwp_twin.identify.logs import read_log

    log = read_log(DATA / "chirp-b.csv")
    row = compare(log, run_estimator(log, make_estimator("homd", rig(), 0.002)))
    peak = float(np.max(np.abs(row["theta_dot_reference"])))
    # The swing reaches ≈ 5 rad/s; HOMD with the rig's model part stays within 3 % of it
    # (measured 0.05 rad/s), the 48-count wheel within 2 rad/s of a 50 rad/s wheel.
    assert peak > 3.0
    assert row["theta_dot_rms"] < 0.03 * peak
    assert row["wheel_speed_rms"] < 2.0
    assert row["bias_final"] is None  # homd estimates no bias


def test_the_cli_writes_json_and_plot_and_rejects_bad_options(tmp_path, capsys):
    out = tmp_path / "est.json"
    argv = ["estimate", str(DATA / "vise-constant-0.25a.csv"), "--estimator", "homd-bias",
            "--estimator-option", "bias_gain=-0.02", "--json", str(out),
            "--plot", str(tmp_path / "est.png")]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["options"] == {"bias_gain": -0.02}
    (row,) = data["logs"]
    assert row["kind"] == "clamped" and len(row["t"]) == len(row["theta_dot_hat"])
    assert (tmp_path / "est.png").read_bytes().startswith(b"\x89PNG")
    capsys.readouterr()
    bad = ["estimate", str(DATA / "chirp-a.csv"), "--estimator", "homd",
           "--estimator-option", "nonsense=1"]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown option 'nonsense'" in err


@pytest.mark.parametrize("settle", ["-1", "nan"])
def test_a_bad_settling_time_is_rejected(capsys, settle):
    assert main(["estimate", str(DATA / "chirp-a.csv"), "--estimator", "homd",
                 "--settle", settle]) == 2
    assert "--settle" in capsys.readouterr().err


def test_the_cli_states_the_same_settling_default_and_starts_without_scipy_signal():
    import subprocess
    import sys

    from rwp_twin.commands import estimate
    from rwp_twin.identify import offline

    assert estimate.DEFAULT_SETTLE == offline.DEFAULT_SETTLE
    # Even the full parser (every command's module) must not import scipy.signal, which
    # only the identification needs (seconds to import under load).
    code = ("import sys, rwp_twin.cli as c; c.build_parser(); "
            "print(sorted(m for m in ('scipy.signal',) if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True, timeout=300)
    assert result.stdout.strip() == "[]"
