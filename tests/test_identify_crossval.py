"""``rwp-twin identify --cross-validate`` (issue 17, item 1) on the authors' five logs,
shortened to their first 3 s for the test's time: one row per log, the held-out log
absent from its refit's inputs, the JSON schema, the undetermined and diverged rows, the
same numbers as a refit and ``--validate`` by hand, and Ctrl-C during the refits."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.identify import fit as fit_module
from rwp_twin.identify.crossval import cross_validate
from rwp_twin.identify.logs import AUTHORS_HEADER, Log, read_csv
from rwp_twin.identify.physical import lumped_of
from rwp_twin.params import rig
from tests.identify_helpers import no_fit  # noqa: F401 - a fixture, used by name

DATA = Path(__file__).parent / "data" / "rig-2018"
NAMES = ("chirp-a.csv", "chirp-b.csv", "vise-constant-0.25a.csv", "vise-constant-0.5a.csv",
         "vise-constant-0.625a.csv")
SHORT = 3.0
"""Seconds kept of each log: the chirps' swing and the vise runs' spin-up are in them."""
ROW_KEYS = {"fold", "held_out", "kind", "status", "reason", "theta_rms", "wheel_rms",
            "fitted_on", "lumped", "change", "not_identifiable", "fit_seconds"}
LUMPED_KEYS = {"a1", "b1", "b2", "pendulum_viscous", "pendulum_coulomb", "wheel_viscous",
               "wheel_coulomb", "pendulum_drag", "wheel_drag"}
MODEL = ("--model", "viscous+coulomb")
"""The structure these tests cross-validate (``--model auto`` has its own tests)."""


def _write_authors_csv(path: Path, log: Log) -> Path:
    reference = log.reference if log.reference is not None else log.current
    table = np.column_stack([log.t, reference, log.current, log.wheel, log.theta])
    np.savetxt(path, table, fmt="%.10g", delimiter=",", header=",".join(AUTHORS_HEADER),
               comments="")
    return path


def _shortened(log: Log, seconds: float) -> Log:
    keep = log.t <= log.t[0] + seconds
    assert log.reference is not None
    return dataclasses.replace(log, t=log.t[keep], current=log.current[keep],
                               wheel=log.wheel[keep], theta=log.theta[keep],
                               reference=log.reference[keep])


@pytest.fixture(scope="module")
def short_logs(tmp_path_factory) -> list[str]:
    """The five shared logs cut to their first SHORT seconds, as the authors' CSV."""
    folder = tmp_path_factory.mktemp("short")
    return [str(_write_authors_csv(folder / name, _shortened(read_csv(DATA / name), SHORT)))
            for name in NAMES]


@pytest.fixture(scope="module")
def cross_validated(short_logs, tmp_path_factory):
    """The CLI end to end, with every call of the fit recorded (the files it was given)."""
    out = tmp_path_factory.mktemp("cv") / "cv.json"
    calls: list[list[str]] = []
    real_fit = fit_module.fit

    def recording_fit(logs, *args, **kwargs):
        calls.append([log.file for log in logs])
        return real_fit(logs, *args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(fit_module, "fit", recording_fit)
        status = main(["identify", *short_logs, "--cross-validate", "--json", str(out),
                       *MODEL])
    assert status == 0
    return calls, json.loads(out.read_text())


def test_one_row_per_log_and_the_held_out_log_is_not_in_its_refit(short_logs,
                                                                    cross_validated):
    calls, data = cross_validated
    rows = data["cross_validation"]
    assert [row["held_out"] for row in rows] == short_logs
    assert [row["fold"] for row in rows] == [1, 2, 3, 4, 5]
    # The fit's own inputs: the joint fit of all five, then each refit without its log.
    assert calls[0] == short_logs
    assert len(calls) == 1 + len(short_logs)
    for row, given in zip(rows, calls[1:], strict=True):
        expected = [f for f in short_logs if f != row["held_out"]]
        assert given == expected
        assert row["fitted_on"] == expected  # what the refit's result says it fitted


def test_the_json_rows_have_the_schema(cross_validated):
    _, data = cross_validated
    for row in data["cross_validation"]:
        assert set(row) == ROW_KEYS
        assert row["status"] == "ok" and row["reason"] is None
        assert row["kind"] == ("free-swing" if "chirp" in row["held_out"] else "clamped")
        assert math.isfinite(row["theta_rms"]) and math.isfinite(row["wheel_rms"])
        assert set(row["lumped"]) == LUMPED_KEYS == set(row["change"])
        for name in LUMPED_KEYS:
            assert row["change"][name] == pytest.approx(
                row["lumped"][name] - data["lumped"][name], rel=1e-12, abs=1e-15)
        assert row["not_identifiable"] == [] and row["fit_seconds"] > 0
    chirp = data["cross_validation"][1]
    # Held out, chirp-b's first 3 s are predicted by the other four within the swing's size
    # (it peaks near 0.2 rad from hanging); a prior-only model misses by 0.2 rad over 10 s.
    assert chirp["theta_rms"] < 0.05


def test_the_numbers_are_those_of_a_refit_and_validate_by_hand(short_logs, cross_validated,
                                                                tmp_path):
    _, data = cross_validated
    row = data["cross_validation"][1]  # chirp-b held out
    rest = [f for f in short_logs if f != row["held_out"]]
    out = tmp_path / "manual.json"
    assert main(["identify", *rest, "--validate", row["held_out"], "--json", str(out),
                 *MODEL]) == 0
    manual = json.loads(out.read_text())
    (validation,) = manual["validation"]
    # Same code, same inputs: equal to rounding (1e-12 relative).
    assert row["theta_rms"] == pytest.approx(validation["theta_rms"], rel=1e-12)
    assert row["wheel_rms"] == pytest.approx(validation["wheel_rms"], rel=1e-12)
    for name in LUMPED_KEYS:
        assert row["lumped"][name] == pytest.approx(manual["lumped"][name], rel=1e-12,
                                                    abs=1e-15)


def test_the_text_table_has_a_row_per_log(short_logs, capsys):
    # Two logs keep it quick: a chirp held out of a chirp, and the other way round.
    assert main(["identify", short_logs[0], short_logs[1], "--cross-validate", *MODEL]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    at = next(i for i, line in enumerate(lines) if "held_out" in line)
    header, table = lines[at], lines[at + 1:]
    assert "θ RMS [rad]" in header and "wheel RMS [rad]" in header and "c_w" in header
    for name in NAMES[:2]:
        (line,) = [ln for ln in table if ln.strip().startswith(name)]
        assert " ok " in line and "free-swing" in line
    assert "2 refit(s) in" in out


def test_leaving_out_a_kind_reports_the_chirps_as_undetermined(short_logs, tmp_path, capsys):
    out = tmp_path / "kind.json"
    assert main(["identify", *short_logs, "--cross-validate", "--group", "kind", *MODEL,
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rows = json.loads(out.read_text())["cross_validation"]
    assert [row["fold"] for row in rows] == [1, 1, 2, 2, 2]
    for row in rows[:2]:  # the chirps, predicted by a fit of the clamped runs alone
        assert row["status"] == "undetermined"
        assert row["theta_rms"] is None and row["wheel_rms"] is None
        assert "a1" in row["reason"] and "clamped only" in row["reason"]
        assert row["fitted_on"] == short_logs[2:]
    for row in rows[2:]:  # the clamped runs, predicted by a fit of the two chirps
        assert row["status"] == "ok" and math.isfinite(row["wheel_rms"])
        assert row["fitted_on"] == short_logs[:2]
    assert "chirp-a.csv: undetermined: the other logs (clamped only) cannot determine a1" \
        in text
    assert "nan" not in text.lower()


def test_a_single_log_has_nothing_to_refit():
    log = _shortened(read_csv(DATA / "chirp-a.csv"), 1.0)
    (row,) = cross_validate([log], lumped_of(rig()))
    assert row["status"] == "undetermined" and row["reason"] == "no log is left to fit without it"
    assert row["theta_rms"] is None and row["lumped"] is None and row["fitted_on"] == []


def _gapped(log: Log, after: int, gap: float) -> Log:
    t = log.t.copy()
    t[after + 1:] += gap
    return dataclasses.replace(log, file="gapped.csv", t=t)


@pytest.fixture(scope="module")
def gapped_pair() -> list[Log]:
    """chirp-b, and chirp-a with a 1000 s gap after its first 1.5 s (the fit cuts it there;
    a prediction integrates across it)."""
    chirp_a = _shortened(read_csv(DATA / "chirp-a.csv"), SHORT)
    return [_shortened(read_csv(DATA / "chirp-b.csv"), SHORT), _gapped(chirp_a, 750, 1000.0)]


def test_a_prediction_across_a_gap_is_reported_as_diverged(gapped_pair):
    rows = cross_validate(gapped_pair, lumped_of(rig()))
    assert rows[0]["status"] == "ok"  # chirp-b, predicted by the pieces of the gapped log
    gapped = rows[1]
    assert gapped["status"] == "diverged", gapped
    assert gapped["theta_rms"] is None and gapped["wheel_rms"] is None
    assert "after sample 750" in gapped["reason"] and "1000 s interval" in gapped["reason"]


def test_a_prediction_that_leaves_the_finite_numbers_is_reported_as_diverged(
        gapped_pair, monkeypatch):
    # The step check above reports the gap first; without it the same prediction, with the
    # bearing's viscous rate held at 50/s (1 s RK4 steps across the gap: h·rate = 50),
    # overflows: the row must then say where, not carry a NaN.
    from rwp_twin.identify import crossval

    monkeypatch.setattr(crossval, "_unstable_interval", lambda *_args: None)
    rows = cross_validate(gapped_pair, lumped_of(rig()), fixed={"wheel_viscous": 50.0})
    gapped = rows[1]
    assert gapped["status"] == "diverged", gapped
    assert gapped["theta_rms"] is None and gapped["wheel_rms"] is None
    assert "left the finite numbers at sample" in gapped["reason"]
    assert int(gapped["reason"].split("at sample ")[1].split()[0]) > 750  # after the gap


STARTUP_DEADLINE = 600.0
"""Seconds allowed until the table's header (imports, compiled simulator, the joint fit, on
a loaded two-core machine)."""
EXIT_DEADLINE = 10.0
"""Seconds allowed between SIGINT and the exit. The requirement is 1 s (each simulation the
fit runs between two looks at the signal takes milliseconds); 10 s leaves room for a loaded
machine, where the interpreter's teardown alone can take seconds."""


@pytest.mark.serial  # SIGINT and a deadline on the exit (docs/testing.md)
def test_ctrl_c_during_the_refits_stops_with_the_interrupted_exit():
    command = [sys.executable, "-m", "rwp_twin.cli", "identify", *(str(DATA / n) for n in NAMES),
               "--cross-validate", *MODEL]
    # SIGINT at its default in the child: a suite started in the background by a shell
    # (CI runners, `make test &`) inherits SIGINT ignored, and the test would measure that.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=_default_sigint)
    try:
        assert process.stdout is not None
        selector = selectors.DefaultSelector()
        selector.register(process.stdout, selectors.EVENT_READ)
        seen, deadline = b"", time.monotonic() + STARTUP_DEADLINE
        while b"held_out" not in seen and time.monotonic() < deadline \
                and process.poll() is None:
            if selector.select(timeout=0.2):
                seen += os.read(process.stdout.fileno(), 65536)
        assert b"held_out" in seen, f"no table header within {STARTUP_DEADLINE} s: {seen!r}"
        assert process.poll() is None, "the refits ended before they could be interrupted"
        process.send_signal(signal.SIGINT)
        sent = time.monotonic()
        while process.poll() is None and time.monotonic() < sent + EXIT_DEADLINE:
            time.sleep(0.02)
        elapsed = time.monotonic() - sent
        assert process.poll() is not None, f"still refitting {EXIT_DEADLINE} s after SIGINT"
        _, err = process.communicate()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, err
    assert err.decode().strip().endswith("rwp-twin identify: interrupted"), err
    assert b"Traceback" not in err
    print(f"exit {elapsed:.2f} s after SIGINT")


@pytest.mark.usefixtures("no_fit")
def test_group_without_cross_validate_is_one_line_and_exit_2(capsys):
    assert main(["identify", str(DATA / "chirp-a.csv"), "--group", "kind"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "rwp-twin identify: error: --group kind: only with --cross-validate"


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
