"""One BLAS thread for SLAM processes.

SLAM's matrices are small (N×3 products, 6×6 and 3×3 solves), so OpenBLAS's worker threads
buy nothing there, and while tracking, local mapping and the BA worker share the cores they
spin and steal CPU from them (KITTI clip at 2,000 features: about 14.5 → 15.8 frames/s at the
median frame; ``benchmarks/bench_slam.py``). The limit is process-wide, as BLAS threads are.
"""

from __future__ import annotations

import cv2  # noqa: F401 - each wheel bundles its own OpenBLAS; load them all before limiting
import numpy  # noqa: F401
import scipy.linalg  # noqa: F401
from threadpoolctl import threadpool_limits

__all__ = ["single_threaded_blas"]


def single_threaded_blas() -> threadpool_limits:
    """Limit every loaded BLAS (numpy's, scipy's and OpenCV's OpenBLAS) to one thread from now
    on; ``.restore_original_limits()`` undoes it."""
    return threadpool_limits(limits=1, user_api="blas")
