"""Reading the user's files safely (issue 23 items 5 and the probe's I4–I10, D3, D4, D12):
kernel files, devices, FIFOs, sockets and directories are refused before they are opened,
a size budget holds before anything is read, and no message quotes the file's content."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

import pytest

from rwp_twin import checks
from rwp_twin.cli import main
from rwp_twin.errors import UserError
from rwp_twin.identify import logs as L
from rwp_twin.identify.logs import LogError, parse_columns, read_log
from rwp_twin.params import ParameterError, load_params

HEADER = ",".join(L.AUTHORS_HEADER) + "\n"
SECRET = "hunter2-do-not-show"


def _within(seconds: float, call):
    """``call()``'s exception (or None) from a thread; fails if it does not end within
    ``seconds``: a read that blocks (FIFO, /proc/kmsg) would hang the test otherwise."""
    outcome: list[BaseException | None] = []

    def target() -> None:
        try:
            call()
            outcome.append(None)
        except BaseException as exc:  # handed to the test, whatever it is
            outcome.append(exc)

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), f"the read still blocks after {seconds} s"
    return outcome[0]


def _one_line(exc: BaseException | None, *fragments: str) -> str:
    assert isinstance(exc, UserError), exc
    text = str(exc)
    assert "\n" not in text
    for fragment in fragments:
        assert fragment in text, text
    return text


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    _one_line(_within(10.0, lambda: read_log(fifo)), str(fifo), "FIFO")
    _one_line(_within(10.0, lambda: load_params(fifo)), str(fifo), "FIFO")


def test_a_socket_and_a_device_are_refused(tmp_path):
    path = tmp_path / "s.csv"
    server = socket.socket(socket.AF_UNIX)
    try:
        server.bind(str(path))
        _one_line(_within(10.0, lambda: read_log(path)), "socket")
    finally:
        server.close()
    # /dev/zero has no end: the old reader ran out of memory after 26 s.
    _one_line(_within(10.0, lambda: read_log("/dev/zero")), "/dev/zero", "/dev")


@pytest.mark.parametrize("path", ["/proc/self/environ", "/proc/kmsg", "/sys/kernel/uevent_seqnum"])
def test_kernel_files_are_refused_unread_and_unquoted(path):
    exc = _within(10.0, lambda: read_log(path))
    text = _one_line(exc, path, "kernel interface")
    assert os.environ.get("PATH", "§") not in text


def test_a_link_to_a_kernel_file_is_refused(tmp_path):
    link = tmp_path / "innocent.csv"
    link.symlink_to("/proc/self/environ")
    _one_line(_within(10.0, lambda: read_log(link)), str(link), "/proc")


def test_a_file_over_the_budget_is_refused_before_reading_with_both_sizes(tmp_path):
    sparse = tmp_path / "sparse.csv"
    with open(sparse, "wb") as handle:  # sparse: no disk used, 2 GB reported
        handle.truncate(2 * 10**9)
    text = _one_line(_within(10.0, lambda: read_log(sparse)), str(sparse))
    assert "2 GB (2000000000 bytes)" in text and f"({L.MAX_LOG_BYTES} bytes)" in text


def test_the_budget_fits_every_shipped_log():
    data = Path(__file__).parent / "data" / "rig-2018"
    sizes = [p.stat().st_size for p in data.glob("*.csv")]
    assert sizes and max(sizes) * 20 < L.MAX_LOG_BYTES


def test_a_directory_is_named_as_one(tmp_path):
    with pytest.raises(ParameterError, match="is a directory"):
        load_params(tmp_path)
    with pytest.raises(UserError, match="is a directory"):
        checks.read_user_file(tmp_path, UserError, "log", 100)


@pytest.mark.parametrize(
    "text",
    [
        f"root:x:19000:0:99999:7:::\nuser:{SECRET}:1\n",  # a shadow-like file, line 2
        f"{SECRET}=1\0PATH=/bin\0",  # an environ-like file
        HEADER + f"0,0,0,0,0\n0.001,{SECRET},0,0,0\n",  # a log with a bad cell
        f"t,{SECRET}\n0,1\n",  # a foreign header
    ],
)
def test_no_message_quotes_the_files_content(tmp_path, text):
    path = tmp_path / "secret.csv"
    path.write_text(text)
    for columns in (None, parse_columns("time=t,current=1,wheel=1,pendulum=1")):
        with pytest.raises(LogError) as info:
            read_log(path, columns)
        assert SECRET not in str(info.value) and "\n" not in str(info.value)


def test_a_bad_cell_is_named_by_line_and_column(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text(HEADER + "0,0,0,0,0\n0.001,0,0,x,0\n")
    with pytest.raises(LogError, match=r"line 3: column 4 of 5 \(rw angle\(rad\)\): expected a"):
        read_log(path)


def test_a_superscript_digit_is_no_column_index(tmp_path, capsys):
    path = tmp_path / "f.csv"
    path.write_text("t,i,w,p\n" + "".join(f"{i},0,0,0\n" for i in range(3)))
    assert main(["identify", "--columns", "time=²,current=i,wheel=w,pendulum=p", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "for time" in err


@pytest.mark.parametrize("row", ["1e300,0,0,0,-3.14", "0.001,0,1e300,0,-3.14",
                                 "0.001,0,0,1e300,-3.14", "0.001,0,0,0,1e300"])
def test_values_no_rig_measures_are_refused(tmp_path, row):
    path = tmp_path / "huge.csv"
    path.write_text(HEADER + "0,0,0,0,-3.14\n" + row + "\n")
    with pytest.raises(LogError, match="is not a measurement"):
        read_log(path)


def test_estimate_refuses_huge_values_in_one_line(tmp_path, capsys):
    path = tmp_path / "hugevals.csv"
    rows = "".join(f"{i * 1e-3},1e300,1e300,1e300,1e300\n" if i % 2 else f"{i * 1e-3},0,0,0,-3\n"
                   for i in range(200))
    path.write_text(HEADER + rows)
    assert main(["estimate", "--estimator", "homd-bias", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a measurement" in err
