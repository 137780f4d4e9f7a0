"""Reading the authors' accelerometer logs (issue 18 item 1): the chirps' five-name header
over nine columns, the free swings' headerless µs columns, rows of unread sensors, and
the same columns through ``--columns``. The logs are in tests/data/rig-2018-accel/."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.identify import logs as L
from rwp_twin.identify.logs import LogError, parse_columns, read_log

DATA = Path(__file__).parent / "data" / "rig-2018-accel"
HEADER = ",".join(L.AUTHORS_HEADER) + "\n"


def test_a_chirp_reads_nine_columns_under_five_names():
    log = read_log(DATA / "chirp-sponge.csv")
    raw = np.loadtxt(DATA / "chirp-sponge.csv", delimiter=",", skiprows=1)
    assert log.accel is not None and log.accel.shape == (len(raw), 4)
    np.testing.assert_array_equal(log.accel, raw[:, 5:9])
    np.testing.assert_array_equal(log.theta, raw[:, 4])
    np.testing.assert_array_equal(log.current, raw[:, 2])
    assert log.theta[0] == pytest.approx(-3.1133)  # the README's note on this file


def test_a_free_swing_reads_microseconds_from_its_own_origin():
    log = read_log(DATA / "adxl3.csv")
    raw = np.loadtxt(DATA / "adxl3.csv", delimiter=",")
    np.testing.assert_allclose(log.t, (raw[:, 0] - raw[0, 0]) * 1e-6, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(log.accel, raw[:, 2:6])
    assert log.kind == "free-swing" and log.experiment == "free-swing"
    assert not log.current.any() and not log.wheel.any()  # no current, no wheel recorded


def test_rows_of_unread_sensors_are_dropped(tmp_path):
    path = tmp_path / "unread.csv"
    rows = ["0.000, 0, 0, 0, -3.1416, 0.0000, 0.0000, 0.0000, 0.0000",
            "0.002, 0, 0, 0, -3.1416, 0.0000, 0.0000, 0.0000, 0.0000"]
    rows += [f"{0.004 + 0.002 * i:.3f}, 0, 0, 0, -3.1416, 0.0078, -0.9906, 0.0, -0.9984"
             for i in range(10)]
    path.write_text(HEADER + "\n".join(rows) + "\n")
    log = read_log(path)
    assert log.unread_rows == 2 and len(log.t) == 10
    assert log.t[0] == pytest.approx(0.004)
    assert np.all(log.accel[:, 1] == -0.9906)


def test_columns_maps_the_readings_with_units(tmp_path):
    path = tmp_path / "mine.csv"
    lines = ["t_ms,amps,rotor,pend,ax,ay,bx,by"]
    lines += [f"{i},0.5,0,{-math.pi},0,-9.80665,0.0,-9.80665" for i in range(5)]
    path.write_text("\n".join(lines) + "\n")
    columns = parse_columns("time=t_ms:ms,current=amps,wheel=rotor,pendulum=pend,"
                            "accel_ax=ax:m/s2,accel_ay=ay:m/s2,accel_bx=bx:m/s2,accel_by=by:m/s2")
    log = read_log(path, columns)
    np.testing.assert_allclose(log.accel[:, 1], -1.0)
    np.testing.assert_allclose(log.t, np.arange(5) * 1e-3)


def test_a_headerless_file_maps_by_index(tmp_path):
    path = tmp_path / "bare.csv"
    path.write_text("".join(f"{i * 0.01},1.0,0.0,-3.14\n" for i in range(5)))
    log = read_log(path, parse_columns("time=0,current=1,wheel=2,pendulum=3"))
    assert len(log.t) == 5 and log.accel is None


def test_three_of_four_accelerometer_columns_is_refused(tmp_path):
    path = tmp_path / "three.csv"
    path.write_text("t,i,w,p,ax,ay,bx\n0,0,0,0,0,1,0\n0.1,0,0,0,0,1,0\n")
    columns = parse_columns("time=t,current=i,wheel=w,pendulum=p,accel_ax=ax,accel_ay=ay,"
                            "accel_bx=bx")
    with pytest.raises(LogError, match=r"three.csv: accelerometer columns need all four.*"
                                       r"missing accel_by"):
        read_log(path, columns)


def test_an_acceleration_unit_is_refused_for_an_angle():
    with pytest.raises(L.UserError, match="pendulum: unit 'g' is not a rad unit"):
        parse_columns("time=0,current=1,wheel=2,pendulum=3:g")


def test_pieces_keep_their_readings():
    log = read_log(DATA / "adxl3.csv")
    pieces, _ = L.usable_pieces([log])
    assert pieces[0].accel is not None and len(pieces[0].accel) == len(pieces[0].t)
