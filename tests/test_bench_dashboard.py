"""``rwp-twin bench dashboard``: ``--pages`` is checked before anything starts, and with
``--browser`` every page it opens is measured (the two-page lag figures of docs/dashboard.md's
*Pace* come from it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from browser import chromium_executable, unavailable

from rwp_twin.bench.dashboard import MAX_PAGES
from rwp_twin.cli import main


@pytest.mark.parametrize(("argv", "reason"), [
    (["--browser", "--pages", "0"], "--pages"),
    (["--browser", "--pages", str(MAX_PAGES + 1)], "--pages"),
    (["--pages", "2"], "only with --browser"),
])
def test_a_bad_pages_count_is_refused_before_the_loop_starts(argv, reason, capsys):
    assert main(["bench", "dashboard", *argv]) == 2
    error = capsys.readouterr().err
    assert "rwp-twin bench: error:" in error and reason in error, error


@pytest.mark.serial  # a real-time loop process and Chromium (docs/testing.md)
@pytest.mark.timeout(600)
def test_two_pages_are_both_measured(tmp_path):
    if chromium_executable() is None:
        unavailable("Chromium not found (Debian package chromium)")
    out = tmp_path / "figures.json"
    run = subprocess.run(
        [sys.executable, "-m", "rwp_twin", "bench", "dashboard", "--browser", "--pages", "2",
         "--duration", "1", "--json", str(out)],
        capture_output=True, text=True, timeout=540, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert run.returncode == 0, run.stderr[-2000:]
    figures = json.loads(out.read_text())
    chromium = figures["+ chromium"]
    assert chromium["pages_measured"] == 2 and chromium["page_lag_s"] is not None
    assert "2 pages measured" in run.stdout, run.stdout
    loads = chromium["page_load_s"]
    assert len(loads) == 2 and all(0 < load < 120 for load in loads), loads
    assert "page load (goto to the panel shown)" in run.stdout, run.stdout
    assert figures["loop alone"]["pages_measured"] == 0
