"""What the hostile probe found in identify/estimate (issue 23, probe part 2 I1–I16): gaps
cut with a warning, sub-steps sized per interval, non-physical --fix values and too short
logs refused in one line, doubtful kinds and time units named."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.identify import fit as fit_module
from rwp_twin.identify import model
from rwp_twin.identify.logs import (
    AUTHORS_HEADER,
    Log,
    LogError,
    read_log,
    split_at_gaps,
    usable_pieces,
)
from tests.identify_helpers import no_fit  # noqa: F401 - a fixture, used by name

DATA = Path(__file__).parent / "data" / "rig-2018"
HEADER = ",".join(AUTHORS_HEADER) + "\n"
RIG = model.Lumped(a1=48.9, b1=-1.49, b2=30.5, pendulum_viscous=0.044,
                   pendulum_coulomb=0.0, wheel_viscous=0.017, wheel_coulomb=2.2)


def _csv(path: Path, t: np.ndarray, theta: np.ndarray | None = None) -> Path:
    theta = np.full_like(t, -3.0) if theta is None else theta
    rows = "".join(f"{a!r},0.1,0.1,{a * 3!r},{b!r}\n"
                   for a, b in zip(t.tolist(), theta.tolist(), strict=True))
    path.write_text(HEADER + rows)
    return path


def test_a_gap_is_cut_with_a_warning_saying_where():
    t = np.arange(0.0, 1.0, 1e-3)
    t[-1] += 1000.0  # the probe's chirp_gap1000: only the last row late
    log = Log("gap.csv", t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
    pieces, warnings = split_at_gaps(log)
    assert [len(p.t) for p in pieces] == [999, 1]
    (line,) = warnings
    assert "gap.csv" in line and "after sample 998" in line and "t = 0.998 s" in line
    kept, notes = usable_pieces([log])
    assert [len(p.t) for p in kept] == [999]
    assert any("1 sample(s)" in n and "left out" in n for n in notes)


def test_a_fit_over_a_log_with_a_late_row_fits_the_rest_and_warns(tmp_path):
    lines = (DATA / "chirp-a.csv").read_text().splitlines()
    last = lines[-1].split(",")
    last[0] = repr(float(last[0]) + 1000.0)
    path = tmp_path / "chirp_gap1000.csv"
    path.write_text("\n".join([*lines[:-1], ",".join(last)]) + "\n")
    log = read_log(path)
    result = fit_module.fit([log], RIG)
    assert any("a gap of 1000" in w for w in result.warnings), result.warnings
    assert len(result.logs[0].t) == len(log.t) - 1
    assert 40 < result.lumped.a1 < 60  # the rig's 48.9 [1/s²], from the unharmed part


def test_sub_steps_are_sized_per_interval_and_accurate():
    # One interval 200× the others: the per-interval sizing integrates it with as many
    # sub-steps as it needs and every other interval with one, the uniform sizing cuts
    # every interval like the longest (the old cost). Against a reference cut 50× finer,
    # the per-interval result is as accurate as the uniform one (their error, ~1e-4 rad,
    # is RK4's on the long interval's stability-sized steps), and they agree to 1e-7 rad.
    t = np.concatenate([np.arange(0.0, 0.5, 1e-3), 0.5 + 0.2 + np.arange(0.0, 0.5, 1e-3)])
    current = np.sin(7.0 * t)
    p = RIG.vector()
    x0 = np.array([-math.pi + 0.3, 0.0, 0.0, 0.0])
    uniform = model.simulate(p, model.FREE, t, current, x0,
                             model.substeps_for(p, float(np.max(np.diff(t)))))
    sized = model.simulate(p, model.FREE, t, current, x0, 1, model.stable_step(p))
    fine = model.simulate(p, model.FREE, t, current, x0, 50, model.stable_step(p) / 50)
    angles = [0, 2]
    assert np.max(np.abs(sized - uniform)[:, angles]) < 1e-7
    error_sized = np.max(np.abs(sized - fine)[:, angles])
    assert error_sized <= 1.01 * np.max(np.abs(uniform - fine)[:, angles]) + 1e-9


def test_the_sub_step_count_is_bounded_whatever_the_interval():
    p = RIG.vector()
    assert model.substeps_for(p, 1e300) == model.MAX_SUBSTEPS
    assert model.substeps_for(p, math.inf) == model.MAX_SUBSTEPS
    t = np.array([0.0, 1e9])  # one interval of 1e9 s: no int overflow, bounded work
    x = model.simulate(p, model.CLAMPED, t, np.zeros(2), np.zeros(4), 1, model.stable_step(p))
    assert x.shape == (2, 4)


@pytest.mark.parametrize(
    ("fix", "fragment"),
    [
        ("wheel_coulomb=1e6", "--fix wheel_coulomb: 1e+06 rad/s^2 is outside [0, 10000]"),
        ("pendulum_coulomb=1e6", "--fix pendulum_coulomb: 1e+06 rad/s^2 is outside [0, 1000]"),
        ("a1=1e300", "--fix a1: 1e+300 1/s^2 is outside [0, 10000]"),
        ("b1=5", "--fix b1: 5 rad/(s^2*A) is outside"),
        ("k=1e9", "--fix k: 1e+09 N·m/A is outside (0, 10]"),
    ],
)
@pytest.mark.usefixtures("no_fit")
def test_a_fix_outside_its_physical_range_is_refused_before_the_fit(capsys, fix,
                                                                    fragment):
    assert main(["identify", str(DATA / "chirp-a.csv"), "--fix", fix]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err


@pytest.mark.parametrize(("times", "fragment"), [
    ([0.0, 0.001], "2 samples over 0.001 s"),
    ([0.0, 1e-300, 2e-300], "3 samples over 2e-300 s"),
    (list(np.arange(0.0, 0.1, 1e-3)), "100 samples over 0.099 s"),
])
def test_too_short_logs_are_refused_in_one_line(tmp_path, capsys, times, fragment):
    path = _csv(tmp_path / "short.csv", np.array(times))
    for argv in (["identify", str(path)], ["estimate", "--estimator", "homd", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and fragment in err and "at least 50 samples" in err


def test_the_fit_passes_on_the_kind_warnings():
    chirp = read_log(DATA / "chirp-a.csv")
    lie = replace(chirp, declared_kind="clamped")
    warning = lie.kind_warning()
    assert warning is not None
    _, notes = usable_pieces([lie])
    assert warning in notes


def test_a_time_column_in_milliseconds_is_hinted(tmp_path):
    t = np.arange(0.0, 2000.0, 1.0)  # 2 s at 1 kHz, read as seconds
    path = _csv(tmp_path / "ms.csv", t, -3.0 + 0.3 * np.sin(t / 100.0))
    _, notes = usable_pieces([read_log(path)])
    assert any("median time step is 1 s" in n and "time=NAME:ms" in n for n in notes)


def test_a_file_with_a_gap_of_1e8_s_is_estimated_without_a_huge_grid(tmp_path, capsys):
    t = np.arange(0.0, 1.0, 1e-3)
    t[-1] += 1e8
    path = _csv(tmp_path / "vise_gap1e8.csv", t)
    assert main(["estimate", "--estimator", "homd", str(path)]) == 0
    assert "a gap of 1e+08 s" in capsys.readouterr().err


def test_a_log_must_be_read_before_split(tmp_path):
    with pytest.raises(LogError):
        read_log(_csv(tmp_path / "one.csv", np.array([0.0])))
