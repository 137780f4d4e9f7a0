"""Key numba's on-disk cache by the package's own sources.

numba checks a cached function only against the source file it is defined in,
so after an edit of ``model.py`` a caller in ``sizing/`` or ``control/`` could
keep running machine code compiled against the old ``accelerations``. Pointing
``NUMBA_CACHE_DIR`` at a directory named after a digest of every source file
of the package makes any edit start a fresh cache, and leaves unchanged
checkouts with their fast start-up.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from pathlib import Path

_KEEP_SECONDS = 86400.0
"""Caches of other source versions untouched for this long are removed (another
checkout may be using a recent one right now)."""

_PACKAGE = Path(__file__).resolve().parent


def source_digest(package: Path = _PACKAGE) -> str:
    """A short digest of every ``.py`` file below ``package`` (paths and contents)."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rwp-twin" / "numba"


def configure() -> None:
    """Point numba at the cache for the current sources unless the user chose a directory."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = _cache_root()
    target = root / source_digest()
    try:
        target.mkdir(parents=True, exist_ok=True)
        os.utime(target)
        now = time.time()
        for stale in root.iterdir():
            if stale != target and stale.is_dir() and now - stale.stat().st_mtime > _KEEP_SECONDS:
                shutil.rmtree(stale, ignore_errors=True)
    except OSError:
        return  # an unwritable home: numba falls back to __pycache__ next to the sources
    os.environ["NUMBA_CACHE_DIR"] = str(target)
    if "numba" in sys.modules:  # imported before us: its config is already read
        sys.modules["numba"].config.CACHE_DIR = str(target)
