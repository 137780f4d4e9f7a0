"""The runtime directory (sockets, announcements) is refused unless only this user can write it.

Whoever can write it can replace a loop's socket and stand between a client and the loop
(probe finding 2), so a directory made by another account, or with group/other write bits,
or a symlink in its place, is refused with one line naming it; the CLI exits 2.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import pytest

from rwp_twin.runtime.shm import UnsafeRuntimeDirectoryError, runtime_directory


@pytest.fixture
def temp_root(tmp_path, monkeypatch):
    """A fresh temp directory as the system's, with no XDG_RUNTIME_DIR."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def test_a_fresh_directory_is_made_private(temp_root):
    path = runtime_directory()
    assert path == temp_root / f"rwp-twin-{os.getuid()}"
    assert path.stat().st_mode & 0o777 == 0o700


@pytest.mark.parametrize("mode", [0o777, 0o1777, 0o720, 0o702])
def test_group_or_other_write_bits_are_refused(temp_root, mode):
    path = temp_root / f"rwp-twin-{os.getuid()}"
    path.mkdir()
    os.chmod(path, mode)
    with pytest.raises(UnsafeRuntimeDirectoryError, match="writable by group or others"):
        runtime_directory()


def test_a_directory_of_another_user_is_refused(temp_root, monkeypatch):
    path = temp_root / f"rwp-twin-{os.getuid()}"
    path.mkdir(mode=0o700)
    if os.getuid() == 0:
        os.chown(path, 65534, 65534)
    else:  # cannot give a directory away: pretend to be someone else instead
        real = os.getuid()
        monkeypatch.setattr(os, "getuid", lambda: real + 1)
        path = path.rename(temp_root / f"rwp-twin-{real + 1}")
    with pytest.raises(UnsafeRuntimeDirectoryError, match="not by you"):
        runtime_directory()


def test_a_symlink_in_its_place_is_refused(temp_root):
    target = temp_root / "elsewhere"
    target.mkdir(mode=0o700)
    (temp_root / f"rwp-twin-{os.getuid()}").symlink_to(target)
    with pytest.raises(UnsafeRuntimeDirectoryError, match="not a directory"):
        runtime_directory()


def test_the_cli_says_so_in_one_line_and_exits_2(tmp_path):
    path = tmp_path / f"rwp-twin-{os.getuid()}"
    path.mkdir()
    os.chmod(path, 0o777)
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    env["TMPDIR"] = str(tmp_path)
    result = subprocess.run(
        [sys.executable, "-m", "rwp_twin", "run", "--duration", "0.1", "--rt-priority", "0",
         "--no-status"], capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "writable by group or others" in lines[0], result.stderr
    assert not list(path.iterdir()), "something was created in the refused directory"
