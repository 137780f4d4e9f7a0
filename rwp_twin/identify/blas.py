"""OpenBLAS's thread count, limited for a block of code (numpy's and scipy's copies).

The identification's linear algebra is on tall, narrow matrices: ≈ 50 000 residuals ×
8 constants for the five shared logs (the SVD of scipy's trust region, the J·v products
of its step). On this project's 2-core machine OpenBLAS's own threads make those slower,
not faster (one thread: the SVD of a 50 000 × 9 matrix 25 ms against 41 ms with two;
``identify --cross-validate`` on the five logs 2.5× less CPU, docs/identification.md),
and with one thread the result no longer depends on how many cores the machine has.

The numpy and scipy wheels each bundle an OpenBLAS (``libscipy_openblas64_`` and
``libscipy_openblas``), each with a thread pool of its own: both are found among the
process's loaded libraries and set through their ``*_set_num_threads`` entry points
(what threadpoolctl does, without the dependency). Where none is found (another BLAS,
a system without ``/proc/self/maps``) :func:`blas_threads` changes nothing.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

_ENTRY_POINTS = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)
"""(set, get) of the thread count, as each OpenBLAS build names them."""

Pool = tuple[Callable[[int], None], Callable[[], int]]
"""The (set, get) of one OpenBLAS's thread count."""


def _loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS libraries mapped into this process (Linux)."""
    paths: list[str] = []
    try:
        lines = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return paths
    for line in lines:
        fields = line.split(maxsplit=5)
        if len(fields) == 6:
            path = fields[5].strip()
            if "openblas" in Path(path).name.lower() and path not in paths:
                paths.append(path)
    return paths


@functools.cache
def openblas_pools() -> tuple[Pool, ...]:
    """The (set, get) thread-count functions of every OpenBLAS numpy and scipy loaded."""
    import numpy  # noqa: F401  (their libraries are mapped once imported)
    import scipy.linalg  # noqa: F401

    pools: list[Pool] = []
    for path in _loaded_openblas():
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _ENTRY_POINTS:
            setter, getter = getattr(library, set_name, None), getattr(library, get_name, None)
            if setter is not None and getter is not None:
                setter.argtypes, setter.restype = [ctypes.c_int], None
                getter.argtypes, getter.restype = [], ctypes.c_int
                pools.append((setter, getter))
                break
    return tuple(pools)


@contextmanager
def blas_threads(count: int) -> Iterator[None]:
    """Run the block with every OpenBLAS of the process at ``count`` threads (≥ 1), and
    put back the counts they had. The count is the process's: other threads' BLAS calls
    during the block get it too (their speed changes, not their correctness)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count!r}")
    pools = openblas_pools()
    before = [get() for _, get in pools]
    for set_count, _ in pools:
        set_count(count)
    try:
        yield
    finally:
        for (set_count, _), previous in zip(pools, before, strict=True):
            set_count(previous)
