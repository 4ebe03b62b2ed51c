"""vslam.slam.blas: every loaded BLAS runs one thread under the limit, and the limit undoes."""

from __future__ import annotations

from threadpoolctl import threadpool_info, threadpool_limits

from vslam.slam.blas import single_threaded_blas


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]


def test_every_blas_is_single_threaded_until_restored() -> None:
    with threadpool_limits(limits=2, user_api="blas"):  # a known starting point above 1
        before = _blas_threads()
        assert before and all(n <= 2 for n in before)
        limit = single_threaded_blas()
        try:
            # numpy's, scipy's and OpenCV's libraries are all loaded by the module: all at 1
            assert _blas_threads() and all(n == 1 for n in _blas_threads())
            assert len(_blas_threads()) >= len(before)
        finally:
            limit.restore_original_limits()
        assert _blas_threads()[: len(before)] == before
