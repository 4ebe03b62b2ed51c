"""The one Hamming-distance kernel for binary ORB descriptors, shared by every matcher."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["hamming_pairs", "popcount_words"]

_POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def _u64(desc: NDArray[np.uint8]) -> NDArray[np.uint64]:
    """View (..., 32) uint8 descriptors as (..., 4) uint64 words (for hardware popcount)."""
    return np.ascontiguousarray(desc).view(np.uint64)


def popcount_words(x: NDArray[np.uint64]) -> NDArray[np.int32]:
    """Set bits of (..., 4) uint64 words (XORed descriptors), summed over the last axis. The
    four counts are added explicitly: ``.sum(axis=-1)`` over a length-4 axis took 2.5× the
    time of the whole XOR + popcount."""
    if not hasattr(np, "bitwise_count"):  # pragma: no cover - numpy < 2
        return _POPCOUNT8[np.ascontiguousarray(x).view(np.uint8)].sum(axis=-1, dtype=np.int32)
    c = np.bitwise_count(x)
    out = c[..., 0].astype(np.int32)
    out += c[..., 1]
    out += c[..., 2]
    out += c[..., 3]
    return out


def hamming_pairs(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int32]:
    """Hamming distances of broadcastable (..., 32) uint8 arrays (XOR + popcount on uint64).

    numpy >= 2 counts bits in hardware (``np.bitwise_count``); older numpy uses a byte table
    (:func:`popcount_words`).
    """
    return popcount_words(np.bitwise_xor(_u64(a), _u64(b)))
