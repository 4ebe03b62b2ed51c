"""The numpy array aliases the library annotates with, defined once (not per module)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["F32", "F64", "I64", "U8", "IntArray"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
U8 = NDArray[np.uint8]
#: Index arrays (what ``np.nonzero``/``searchsorted`` give).
IntArray = NDArray[np.intp]
