"""How clients find a running loop by name: an announcement file beside its socket.

A loop called ``name`` writes ``<runtime dir>/<name>.json`` (its pid, socket,
telemetry segment, rate and base parameters) once it listens, and removes it
when it stops. An announcement whose pid is dead is stale and ignored, and
:func:`sweep_stale_files` (run by every loop that starts) removes it with its
socket, so a loop killed by SIGKILL leaves nothing behind past the next start.
This module imports nothing heavy, so a light client (a recorder, a plotter)
starts quickly.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

from rwp_twin.runtime.channel import LoopUnavailableError
from rwp_twin.runtime.shm import check_name, pid_alive, runtime_directory

PARTIAL_FILE_AGE = 60.0
"""A half-written announcement (``.tmp``) older than this is a leftover [s]."""


def announcement_path(name: str) -> Path:
    """Where the loop called ``name`` announces itself."""
    return runtime_directory() / f"{check_name(name)}.json"


MAX_SOCKET_PATH = 107
"""Longest ``AF_UNIX`` socket path Linux binds [bytes] (sun_path holds 108 with the NUL)."""


def socket_path(name: str) -> Path:
    """The command socket of the loop called ``name``; ValueError if the path is too long to
    bind (a long ``TMPDIR``)."""
    path = runtime_directory() / f"{check_name(name)}.sock"
    size = len(str(path).encode())
    if size > MAX_SOCKET_PATH:
        raise ValueError(
            f"socket path {str(path)!r} is {size} bytes, over the {MAX_SOCKET_PATH} a Unix "
            "socket may have: use a shorter TMPDIR or XDG_RUNTIME_DIR, or a shorter --name"
        )
    return path


def read_announcement(name: str) -> dict[str, Any]:
    """The announcement of a live loop; LoopUnavailableError when none runs under ``name``."""
    path = announcement_path(name)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise LoopUnavailableError(f"no loop named {name!r} is running") from None
    if not pid_alive(int(data.get("pid", 0))):
        raise LoopUnavailableError(
            f"no loop named {name!r} is running (stale announcement of pid {data.get('pid')})"
        )
    return data


def ensure_name_free(name: str) -> None:
    """LoopUnavailableError if a live loop already runs under ``name``."""
    try:
        other = read_announcement(name)
    except LoopUnavailableError:
        return
    raise LoopUnavailableError(
        f"a loop named {name!r} is already running (pid {other['pid']}); choose another name"
    )


def write_announcement(name: str, data: dict[str, Any]) -> Path:
    """Announce a loop (atomically); LoopUnavailableError if a live loop has the name."""
    ensure_name_free(name)
    path = announcement_path(name)
    temporary = path.with_suffix(".tmp")
    temporary.write_text(json.dumps(data), encoding="utf-8")
    temporary.replace(path)
    return path


def sweep_stale_files() -> list[Path]:
    """Remove announcements of dead loops with their sockets, and sockets or half-written
    announcements that no announcement claims and that are older than
    :data:`PARTIAL_FILE_AGE` (a starting loop binds its socket just before it announces);
    the paths removed. Nothing is probed: a connection would count as a client."""
    root = runtime_directory()
    removed: list[Path] = []
    claimed: set[Path] = set()
    for path in root.glob("*.json"):
        claimed.add(root / f"{path.stem}.sock")
        try:
            pid = int(json.loads(path.read_text(encoding="utf-8")).get("pid", 0))
        except (OSError, ValueError, TypeError, AttributeError):
            pid = 0
        if not (pid > 0 and pid_alive(pid)):
            removed += [path, root / f"{path.stem}.sock"]
    now = time.time()
    for path in [*root.glob("*.sock"), *root.glob("*.tmp")]:
        if path in claimed:
            continue
        with contextlib.suppress(OSError):
            if now - path.lstat().st_mtime > PARTIAL_FILE_AGE:
                removed.append(path)
    gone = []
    for path in removed:
        with contextlib.suppress(OSError):
            path.unlink()
            gone.append(path)
    return gone
