"""Named shared-memory segments and the directory where running loops announce themselves.

A segment is a file in ``/dev/shm`` (RAM-backed on Linux; the system temp
directory elsewhere) mapped with ``mmap``. This is what
``multiprocessing.shared_memory`` does underneath, minus its resource tracker:
on Python 3.11 the tracker of every *attaching* process unlinks the segment
when that process exits, which would let a dashboard that quits take the loop's
telemetry with it. Here only the creator unlinks; a segment left by a creator
killed with SIGKILL (its name carries the creator's pid) is removed by the next
creator.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import re
import stat
import tempfile
from pathlib import Path

from rwp_twin.errors import UserError

PREFIX = "rwp-twin-"
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def shm_directory() -> Path:
    """Where segments live: ``/dev/shm`` when present, else the temp directory."""
    shm = Path("/dev/shm")
    return shm if shm.is_dir() else Path(tempfile.gettempdir())


class UnsafeRuntimeDirectoryError(UserError):
    """The runtime directory could be written by someone else; the message says how."""


def runtime_directory() -> Path:
    """Private directory (mode 0700) for loop sockets and announcements.

    Raises UnsafeRuntimeDirectoryError when the directory is not one this user
    alone can write: whoever can write it can replace a loop's socket or
    announcement and so stand between a client and the loop.
    """
    base = os.environ.get("XDG_RUNTIME_DIR")
    if base:
        root = Path(base) / "rwp-twin"
    else:
        root = Path(tempfile.gettempdir()) / f"rwp-twin-{os.getuid()}"
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private_directory(root)
    return root


def check_private_directory(path: Path) -> None:
    """UnsafeRuntimeDirectoryError unless ``path`` is a real directory (not a symlink) owned
    by this user with no group or other write permission."""
    info = os.lstat(path)
    if not stat.S_ISDIR(info.st_mode):
        raise UnsafeRuntimeDirectoryError(
            f"runtime directory {path}: not a directory (a symlink or file); remove it")
    if info.st_uid != os.getuid():
        raise UnsafeRuntimeDirectoryError(
            f"runtime directory {path}: owned by uid {info.st_uid}, not by you "
            f"(uid {os.getuid()}); someone else made it, so it is refused")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeRuntimeDirectoryError(
            f"runtime directory {path}: writable by group or others "
            f"(mode {stat.S_IMODE(info.st_mode):04o}); refused: run `chmod 700 {path}`")


def check_name(name: str) -> str:
    """``name`` if usable in file names (letters, digits, ``_.-``, ≤ 64), else ValueError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):  # match() lets "x\n" through
        raise ValueError(
            f"loop name {name!r} must be 1–64 letters, digits, '_', '.' or '-'"
        )
    return name


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[0] != "Z"


def sweep_stale_segments() -> None:
    """Unlink segments whose creating process no longer exists."""
    for path in shm_directory().glob(f"{PREFIX}*"):
        pid_text = path.name.rpartition("-")[2]
        if pid_text.isdigit() and not pid_alive(int(pid_text)):
            with contextlib.suppress(OSError):
                path.unlink()


class SharedSegment:
    """A mapped shared-memory file; ``buffer`` is writable for the creator only."""

    def __init__(self, path: Path, buffer: mmap.mmap, owner: bool) -> None:
        self.path = path
        self.buffer = buffer
        self.owner = owner

    @property
    def name(self) -> str:
        """The segment's name, what :meth:`attach` takes."""
        return self.path.name

    @classmethod
    def create(cls, label: str, size: int) -> SharedSegment:
        """A new zero-filled segment of ``size`` bytes named after ``label`` and this pid."""
        sweep_stale_segments()
        path = shm_directory() / f"{PREFIX}{check_name(label)}-{os.getpid()}"
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
        try:
            os.ftruncate(fd, size)
            buffer = mmap.mmap(fd, size)
        except BaseException:
            os.unlink(path)
            raise
        finally:
            os.close(fd)
        return cls(path, buffer, owner=True)

    @classmethod
    def attach(cls, name: str) -> SharedSegment:
        """Map an existing segment read-only; FileNotFoundError when it is gone."""
        path = shm_directory() / name
        fd = os.open(path, os.O_RDONLY)
        try:
            buffer = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
        finally:
            os.close(fd)
        return cls(path, buffer, owner=False)

    def close(self) -> None:
        """Unmap (numpy views must be dropped first); the creator also unlinks."""
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        with contextlib.suppress(BufferError):
            self.buffer.close()
