"""The fit holds the BLAS to one thread (numpy's and scipy's OpenBLAS) and puts it back."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from rwp_twin.identify import fit as fit_module


def _blas_threads() -> list[int]:
    """The thread count of every BLAS loaded in this process."""
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_the_fit_runs_on_one_blas_thread_and_puts_the_count_back(monkeypatch):
    import scipy.linalg  # noqa: F401  (scipy's OpenBLAS is loaded once imported)

    if not _blas_threads():
        pytest.skip("no BLAS that threadpoolctl can see")
    seen = []

    def recording(*args, **kwargs):
        seen.append(_blas_threads())
        raise RuntimeError("stop here")

    monkeypatch.setattr(fit_module, "_fit", recording)
    # Two threads before the fit whatever the machine's cores, so that a fit left at the
    # process's count is seen (on a one-core machine that count would be 1 already).
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        assert set(before) == {2}
        with pytest.raises(RuntimeError, match="stop here"):
            fit_module.fit([], None)  # type: ignore[arg-type]
        # numpy's and scipy's wheels each bundle one OpenBLAS: both held, both given back
        # even though the fit raised.
        assert seen == [[fit_module.FIT_BLAS_THREADS] * len(before)]
        assert _blas_threads() == before
