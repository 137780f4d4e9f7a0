"""OpenBLAS's thread count limited for a block: numpy's and scipy's pools, put back after."""

from __future__ import annotations

import pytest

from rwp_twin.identify.blas import blas_threads, openblas_pools


def test_both_wheels_openblas_are_found_and_set_for_the_block_only():
    pools = openblas_pools()
    if not pools:
        pytest.skip("no OpenBLAS among the loaded libraries (another BLAS)")
    # numpy's and scipy's wheels each bundle one.
    assert len(pools) >= 2
    before = [get() for _, get in pools]
    with blas_threads(1):
        assert [get() for _, get in pools] == [1] * len(pools)
    assert [get() for _, get in pools] == before
    with pytest.raises(RuntimeError), blas_threads(1):
        raise RuntimeError("the counts come back after an error too")
    assert [get() for _, get in pools] == before


def test_a_count_below_one_is_refused():
    with pytest.raises(ValueError, match="count"), blas_threads(0):
        pass


def test_the_fit_runs_on_one_thread(monkeypatch):
    from rwp_twin.identify import fit as fit_module

    pools = openblas_pools()
    if not pools:
        pytest.skip("no OpenBLAS among the loaded libraries (another BLAS)")
    seen = []

    def recording(*args, **kwargs):
        seen.append([get() for _, get in pools])
        raise RuntimeError("stop here")

    monkeypatch.setattr(fit_module, "_fit", recording)
    with pytest.raises(RuntimeError, match="stop here"):
        fit_module.fit([], None)  # type: ignore[arg-type]
    assert seen == [[1] * len(pools)]
