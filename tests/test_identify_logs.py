"""Log readers: the authors' CSV, mapped CSV with units, recordings, and the one-line
rejections of files that cannot serve (exit status 2 on the CLI)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.errors import UserError
from rwp_twin.identify.logs import LogError, expand_paths, parse_columns, read_log, read_logs
from tests.identify_helpers import write_recording

DATA = Path(__file__).parent / "data" / "rig-2018"
HEADER = "time(s),reference current(A),current(A),rw angle(rad),pendulum angle(rad)\n"


def test_the_authors_csv_is_recognised_by_its_header():
    log = read_log(DATA / "chirp-a.csv")
    assert len(log.t) == 5001 and log.kind == "free-swing"
    assert log.theta[0] == pytest.approx(-math.pi, abs=1e-4)  # hanging
    assert log.reference is not None and np.max(np.abs(log.reference - log.current)) > 0.5
    vise = read_log(DATA / "vise-constant-0.5a.csv")
    steps = np.diff(vise.t)
    assert vise.kind == "clamped"
    assert steps.min() < 3e-4 < 7e-4 < steps.max()  # uneven sampling is read as it is


def test_a_byte_order_mark_does_not_hide_the_header(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufeff".encode() + (DATA / "chirp-a.csv").read_bytes())
    assert len(read_log(path).t) == 5001


def test_a_directory_stands_for_its_logs_sorted():
    files = expand_paths([str(DATA)])
    assert [Path(f).name for f in files] == [
        "chirp-a.csv", "chirp-b.csv", "vise-constant-0.25a.csv", "vise-constant-0.5a.csv",
        "vise-constant-0.625a.csv",
    ]
    assert [log.kind for log in read_logs([str(DATA)])] == ["free-swing"] * 2 + ["clamped"] * 3


def test_a_mapped_csv_with_units_reads_like_the_original(tmp_path):
    original = read_log(DATA / "chirp-a.csv")
    path = tmp_path / "foreign.csv"
    rows = np.column_stack([original.t * 1e3, original.current * 1e3,
                            np.degrees(original.theta), original.wheel / (2 * math.pi)])
    np.savetxt(path, rows, delimiter=",", header="ms,mA,pend_deg,wheel_rev", comments="")
    mapping = parse_columns("time=ms:ms,current=mA:mA,pendulum=pend_deg:deg,wheel=3:rev")
    log = read_log(path, mapping)
    # savetxt's 18 significant digits: only the unit conversions' rounding remains.
    np.testing.assert_allclose(log.t, original.t, atol=1e-12)
    np.testing.assert_allclose(log.current, original.current, atol=1e-12)
    np.testing.assert_allclose(log.theta, original.theta, atol=1e-12)
    np.testing.assert_allclose(log.wheel, original.wheel, atol=1e-12)
    assert log.reference is None


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("time=a,current=b,wheel=c", "missing pendulum"),
        ("time=a:furlong,current=b,wheel=c,pendulum=d", "unknown unit"),
        ("time=a:A,current=b,wheel=c,pendulum=d", "not a s unit"),
        ("speed=a,time=a,current=b,wheel=c,pendulum=d", "unknown role"),
    ],
)
def test_a_bad_column_mapping_is_one_clear_error(spec, fragment):
    with pytest.raises(UserError, match=fragment):
        parse_columns(spec)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "empty file"),
        (HEADER, "no data rows"),
        (HEADER + "0,0,0,0,-3.14\n", "only one data row"),
        (HEADER + "0,0,0,0,-3.14\n0.002,0,0,0,-3.14\n0.001,0,0,0,-3.14\n",
         "time is not increasing at sample 2"),
        (HEADER + "0,0,0,0,-3.14\n0.002,0,nan,0,-3.14\n", "current: not a finite number"),
        (HEADER + "0,0,0,0,-3.14\n0.002,0,0\n", "line 3: 3 fields"),
        (HEADER + "0,0,0,0,-3.14\n0.002,0,zero,0,-3.14\n",
         r"line 3: column 3 of 5 \(current\(A\)\): expected a number"),
        ("t,i,angle\n0,0,0\n1,0,0\n", "unknown CSV layout"),
    ],
)
def test_a_file_that_cannot_serve_is_rejected_naming_file_and_problem(tmp_path, text, fragment):
    path = _write(tmp_path, text)
    with pytest.raises(LogError, match=fragment) as info:
        read_log(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_missing_mapped_column_names_it(tmp_path):
    path = _write(tmp_path, "t,i,w\n0,0,0\n1,0,0\n")
    with pytest.raises(LogError, match=r"no column 'p' for pendulum"):
        read_log(path, parse_columns("time=t,current=i,wheel=w,pendulum=p"))


def test_the_cli_gives_one_line_and_exit_2_for_a_bad_log(tmp_path, capsys):
    path = _write(tmp_path, HEADER + "0,0,0,0,-3.14\n")
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "Traceback" not in err
    assert main(["identify", str(tmp_path / "absent.csv")]) == 2
    assert "no such log file" in capsys.readouterr().err


def test_a_recording_is_read_with_the_command_when_the_current_is_unknown(tmp_path):
    t = np.linspace(0.0, 1.0, 101)
    rec = write_recording(tmp_path / "run", t, np.sin(t), 2 * t, np.full_like(t, -math.pi),
                          measured=False)
    log = read_log(rec)
    np.testing.assert_allclose(log.current, np.sin(t), atol=1e-11)
    np.testing.assert_allclose(log.wheel, 2 * t, atol=1e-11)
    assert log.kind == "clamped" and log.file == str(rec)
    assert read_logs([str(tmp_path)])[0].file == str(rec)  # a folder of recordings


def test_a_directory_that_is_no_recording_is_rejected(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="holds no logs"):
        read_logs([str(tmp_path / "empty")])
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "meta.json").write_text("{}")
    with pytest.raises(LogError, match="half"):
        read_logs([str(tmp_path / "half")])
