"""The numba cache directory follows the package sources, so an edit never reuses stale code."""

from __future__ import annotations

from pathlib import Path

import pytest

from rwp_twin import _numba_cache


def test_digest_changes_with_any_source_file(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = _numba_cache.source_digest(tmp_path)
    assert _numba_cache.source_digest(tmp_path) == before
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert _numba_cache.source_digest(tmp_path) != before


def test_configure_uses_a_directory_per_digest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)  # restored after
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    _numba_cache.configure()
    import os

    chosen = Path(os.environ["NUMBA_CACHE_DIR"])
    assert chosen == tmp_path / "rwp-twin" / "numba" / _numba_cache.source_digest()
    assert chosen.is_dir()


def test_configure_respects_the_users_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere/else")
    _numba_cache.configure()
    import os

    assert os.environ["NUMBA_CACHE_DIR"] == "/somewhere/else"
