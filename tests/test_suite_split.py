"""`make test` runs the parallel step and the serial step, and fails if either fails."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _test_recipe() -> str:
    text = (ROOT / "Makefile").read_text()
    match = re.search(r"(?ms)^test:[^\n]*\n((?:\t[^\n]*\n)+)", text)
    assert match, "the Makefile has no test target"
    return match.group(1)


def test_make_test_runs_both_steps_and_keeps_the_first_failure():
    recipe = _test_recipe()
    assert '-n 2 --dist loadfile -m "not serial"' in recipe
    assert "pytest -m serial" in recipe
    # One shell: a failing first step must not stop the second, and the status survives.
    script = recipe.split("$(BIN)/mypy\n", 1)[1].replace("\t", "")
    script = script.replace("\\\n", "").replace("$$", "$")
    for first, second, expected in ((1, 0, 1), (0, 2, 2), (0, 0, 0), (3, 4, 4)):
        fake = script.replace("$(BIN)/python -m pytest -n 2", f"exit_with {first} -n 2")
        fake = fake.replace("$(BIN)/python -m pytest -m serial", f"echo second; exit_with {second}")
        done = subprocess.run(["sh", "-c", f"exit_with() {{ return $1; }}; {fake}"],
                              capture_output=True, text=True, timeout=30)
        assert "second" in done.stdout, f"the serial step did not run after status {first}"
        assert done.returncode == expected, (first, second, done.returncode)


def test_both_steps_select_tests():
    # pytest exits 5 when a step selects nothing: each step must have tests to run.
    marked = [p.name for p in (ROOT / "tests").glob("test_*.py")
              if "pytest.mark.serial" in p.read_text(encoding="utf-8")]
    unmarked = [p.name for p in (ROOT / "tests").glob("test_*.py")
                if "pytest.mark.serial" not in p.read_text(encoding="utf-8")]
    assert marked and unmarked
