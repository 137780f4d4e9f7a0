"""Specs that asked for terabytes, hours or unreadable inputs: one line, exit 2, before any
work (issue 23, S6-S16); and a running study stops on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rwp_twin.cli import main
from rwp_twin.studies import spec as spec_module
from tests.runtime_helpers import wait_for

# A fresh source tree compiles the kernels first: minutes on a loaded 2-core machine.
pytestmark = pytest.mark.timeout(1800)

HEAD = '[study]\nduration = 1.0\n'
CASES = {
    # S6: scenario counts whose expansion needs terabytes
    "draws": ('[study]\ndraws = 1000000000000\nduration = 1.0\n',
              "[study] draws: 1000000000000 is more than the 50000000 allowed"),
    "three-grids": (
        '[study]\ndraws = 1000\nduration = 1.0\n[factors]\n'
        'theta0 = { linspace = [0.0, 0.1, 1000] }\n'
        'theta_dot0 = { linspace = [0.0, 0.1, 1000] }\n'
        'wheel_speed0 = { linspace = [0.0, 0.1, 1000] }\n',
        '[study] draws × [factors] grid: "theta0" (1000) × "theta_dot0" (1000) × '
        '"wheel_speed0" (1000) × draws (1000) = 1e+12 scenarios, about 146 TiB to expand'),
    # S7: a linspace of 10⁹ points (a 32 GB Python list before)
    "linspace": (HEAD + '[factors]\ntheta0 = { linspace = [0.0, 0.1, 1e9] }\n',
                 '"theta0": linspace count 1e+09 is more than the 1000000 points'),
    # S8: delay lines of gigabytes
    "delay": (HEAD + '[factors]\ndelay = 1e6\n', '"delay": 1e+06 s is out of range (at most 1 s)'),
    "delay-samples": (HEAD + '[factors]\ndelay_samples = 1000000000\n',
                      '"delay_samples": 1000000000 is out of range (at most 100000)'),
    "delay-at-rate": (HEAD + '[factors]\nrate = 100\ndelay_samples = 1000\n',
                      '"delay_samples": 1000 samples is more than 1 s at 100 Hz'),
    "delay-chunk": ('[study]\nduration = 1.0\nchunk_size = 100000\n[factors]\ndelay = 1.0\n',
                    "[study] chunk_size: 100000 scenarios × a 1000-sample delay line take"),
    # S9: scenarios that never end
    "duration": ('[study]\nduration = 1e9\n',
                 "[study] duration: 1e+09 s is more than the 3600 s allowed"),
    "rate": (HEAD + '[factors]\nrate = 1e9\n', '"rate": 1e+09 Hz is out of range'),
    "steps": ('[study]\nduration = 3600.0\n[factors]\nrate = 100000\n',
              "[study] duration: 3600 s at 100000 Hz is 3.6e+08 samples per scenario"),
    # S14: values the direct keys refuse, through factors
    "cpr-huge": (HEAD + '[factors]\n"sensors.wheel_cpr" = 1e300\n',
                 '"sensors.wheel_cpr": 1e+300 is out of range (at most 16777216)'),
    "cpr-2^63": (HEAD + '[factors]\n"sensors.wheel_cpr" = 9223372036854775808\n',
                 '"sensors.wheel_cpr": 9223372036854775808 is out of range'),
    "error": (HEAD + '[factors]\n"error.pendulum.mass" = 1e300\n',
              '"error.pendulum.mass": a relative error must be at most 10, got 1e+300'),
    "theta0": (HEAD + '[factors]\ntheta0 = 1e300\n', '"theta0": 1e+300 rad is out of range'),
    "noise-grid": (HEAD + '[factors]\n"sensors.noise_std" = { grid = [0.0, 2.0] }\n',
                   '"sensors.noise_std": grid value 2 rad is out of range (at most 1 rad)'),
    "weight": (HEAD + '[factors]\n"lqr.r" = { uniform = [1.0, 1e300] }\n',
               '"lqr.r": uniform bound 1e+300 is out of range'),
    # S15: refused with no warning lines before the message
    "slow-rate": (HEAD + '[factors]\nrate = 1e-3\n',
                  '"rate": 0.001 Hz is below 10 Hz'),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_oversized_or_unphysical_spec_is_one_line_before_any_work(tmp_path, capsys, case):
    text, wanted = CASES[case]
    path = tmp_path / "spec.toml"
    path.write_text(text, encoding="utf-8")
    started = time.perf_counter()
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"rwp-twin sweep: error: {path}: "), err
    assert wanted in err[0], err
    assert not (tmp_path / "out").exists()
    # Refused from the spec alone: nothing expanded, no cluster started (a generous bound
    # for a loaded machine; expanding the cases above took minutes or exhausted memory).
    assert time.perf_counter() - started < 30.0


def _spec(tmp_path: Path, study_extra: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(f"[study]\n{study_extra}duration = 1.0\n", encoding="utf-8")
    return path


def test_unreadable_spec_files_are_one_line(tmp_path, capsys):
    nested = tmp_path / "nested.toml"  # S10
    nested.write_text(HEAD + '[factors]\n"estimator.gains" = ' + "[" * 3000 + "]" * 3000 + "\n")
    utf16 = tmp_path / "utf16.toml"  # S11
    utf16.write_bytes(HEAD.encode("utf-16"))
    big = tmp_path / "big.toml"
    with big.open("wb") as handle:  # sparse: no disk used
        handle.truncate(spec_module.MAX_FILE_BYTES + 1)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for path, wanted in (
        (nested, "not valid TOML: nested too deeply"),
        (utf16, "not UTF-8 text (byte 0 is 0xff)"),
        (big, "larger than 1024 kB"),
        (fifo, "not a regular file"),
        (tmp_path, "not a regular file"),
    ):
        assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"rwp-twin sweep: error: {path}: "), err
        assert wanted in err[0], err


@pytest.mark.parametrize("params", ["/dev/zero", "fifo", "big.toml", "utf16.toml"])
def test_a_params_file_that_is_no_small_regular_file_is_refused_before_reading(
    tmp_path, capsys, params
):
    """S12: /dev/zero was read until memory ran out; a FIFO blocked for good."""
    os.mkfifo(tmp_path / "fifo")
    with (tmp_path / "big.toml").open("wb") as handle:
        handle.truncate(64 << 20)
    (tmp_path / "utf16.toml").write_bytes("[pendulum]\n".encode("utf-16"))
    spec = _spec(tmp_path, f'params = "{params}"\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rwp-twin sweep: error: {spec}: [study] params: ")
    wanted = {"/dev/zero": "not a regular file", "fifo": "not a regular file",
              "big.toml": "larger than 1024 kB", "utf16.toml": "not UTF-8 text"}[params]
    assert wanted in err[0], err


def test_rate_below_the_bound_prints_no_warning_lines(tmp_path):
    """S15, as a user sees it: the whole stderr of the command is the one line."""
    path = tmp_path / "spec.toml"
    path.write_text(CASES["slow-rate"][0], encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "rwp_twin", "sweep", str(path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"rwp-twin sweep: error: {path}: [factors] \"rate\": 0.001 Hz is below 10 Hz (no loop "
        "balances that slowly)"
    ]


def test_more_workers_than_cores_is_capped_with_a_warning(monkeypatch, capsys):
    """S16: 12 worker processes on 2 cores were started without a word."""
    from rwp_twin.studies.dask_run import local_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert local_workers(12) == 2
    assert capsys.readouterr().err == (
        "rwp-twin sweep: warning: --workers 12 is more than the 2 cores here; starting 2\n"
    )
    assert local_workers(2) == 2 and local_workers(None) == 2
    assert capsys.readouterr().err == ""


LONG = """
[study]
name = "long"
seed = 1
draws = 200000
duration = 2.0
chunk_size = 50

[success]
steady_window = 0.5

[factors]
theta0 = { uniform = [-0.05, 0.05] }
"""
STOP_DEADLINE = 10.0
"""Seconds from SIGINT to the command's exit: it kills the local cluster's workers and
closes the cluster (measured 3.3 s at load 9 on 2 cores; the bound allows for a worse load)."""


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


@pytest.mark.serial  # SIGINT and a deadline on the exit (docs/testing.md)
def test_ctrl_c_stops_a_running_study_and_its_workers(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text(LONG, encoding="utf-8")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "rwp_twin", "sweep", str(path), "--out", str(out),
               "--workers", "1"]
    # SIGINT as a terminal's Ctrl-C delivers it; a child of a background job would
    # otherwise inherit "ignored" and never see it.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, preexec_fn=_default_sigint)
    try:
        wait_for(
            lambda: any((out / "chunks").glob("chunk-*.parquet")) or process.poll() is not None,
            1200.0, "the study's first chunk file (the workers running)",
        )
        assert process.poll() is None, process.communicate()
        children = _children(process.pid)
        process.send_signal(signal.SIGINT)
        sent = time.monotonic()
        wait_for(lambda: process.poll() is not None, STOP_DEADLINE,
                 "the sweep to exit after SIGINT")
        took = time.monotonic() - sent
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
    assert process.returncode != 0
    assert "Traceback" not in stderr, stderr
    assert "interrupted" in stderr, stderr
    wait_for(lambda: not any(Path(f"/proc/{pid}").exists() for pid in children), 30.0,
             "the local cluster's worker processes to be gone")
    print(f"stopped {took:.2f} s after SIGINT")
