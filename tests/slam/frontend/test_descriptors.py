"""The shared Hamming kernel (vslam.slam.frontend.descriptors) against independent bit counts:
``np.unpackbits``, OpenCV's ``cv2.norm(NORM_HAMMING)`` and Python's ``int.bit_count``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vslam.slam.frontend.descriptors import hamming_pairs, popcount_words


def _bits(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Reference Hamming distance: XOR, unpack every byte to 8 bits, count the ones."""
    return np.unpackbits(np.bitwise_xor(a, b), axis=-1).sum(axis=-1)


def test_row_wise_distances_equal_unpackbits_count() -> None:
    """Row i of a against row i of b: the number of differing bits, for random descriptors."""
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    got = hamming_pairs(a, b)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, _bits(a, b))


def test_broadcast_matrix_equals_opencv_hamming_norm() -> None:
    """(N,1,32) against (1,M,32) is the full N×M matrix of OpenCV's Hamming norms."""
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (17, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (23, 32), dtype=np.uint8)
    got = hamming_pairs(a[:, None, :], b[None, :, :])
    ref = np.array([[cv2.norm(p, q, cv2.NORM_HAMMING) for q in b] for p in a])
    assert got.shape == (17, 23)
    np.testing.assert_array_equal(got, ref)
    # one descriptor against many broadcasts the same way
    np.testing.assert_array_equal(hamming_pairs(a[3], b), ref[3])


def test_every_single_bit_flip_is_distance_one_and_the_complement_is_256() -> None:
    """Flipping bit k (of 256) gives distance 1 whatever the word it falls in; ~d gives 256."""
    rng = np.random.default_rng(2)
    d = rng.integers(0, 256, 32, dtype=np.uint8)
    flipped = np.repeat(d[None], 256, axis=0)
    k = np.arange(256)
    flipped[k, k // 8] ^= (1 << (k % 8)).astype(np.uint8)
    np.testing.assert_array_equal(hamming_pairs(d[None], flipped), np.ones(256))
    assert int(hamming_pairs(d, d)) == 0
    assert int(hamming_pairs(d, ~d)) == 256


def test_non_contiguous_inputs_give_the_contiguous_result() -> None:
    """Strided and Fortran-ordered arrays are compared by value, not by their memory layout."""
    rng = np.random.default_rng(3)
    big = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    a = big[::2]  # every other row: strided view
    b = np.asfortranarray(big[1::2])
    assert not a.flags.c_contiguous and not b.flags.c_contiguous
    np.testing.assert_array_equal(hamming_pairs(a, b), _bits(a.copy(), b.copy()))


def test_popcount_words_equals_int_bit_count() -> None:
    """Four uint64 words per row: the sum of Python's exact ``int.bit_count`` of each word."""
    rng = np.random.default_rng(4)
    w = rng.integers(0, np.iinfo(np.uint64).max, (50, 4), dtype=np.uint64, endpoint=True)
    # hand-set rows: empty, full (4×64), alternating bits (4×32), top bit only (4×1)
    w[0] = 0
    w[1] = np.uint64(0xFFFF_FFFF_FFFF_FFFF)
    w[2] = np.uint64(0x5555_5555_5555_5555)
    w[3] = np.uint64(1 << 63)
    ref = [sum(int(x).bit_count() for x in row) for row in w]
    got = popcount_words(w)
    assert got[:4].tolist() == [0, 256, 128, 4]
    assert got.tolist() == ref


def test_byte_table_fallback_equals_hardware_popcount(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without ``np.bitwise_count`` (numpy < 2) the byte-table path counts the same bits."""
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (64, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (64, 32), dtype=np.uint8)
    ref = _bits(a, b)
    monkeypatch.delattr(np, "bitwise_count")
    assert not hasattr(np, "bitwise_count")
    np.testing.assert_array_equal(hamming_pairs(a, b), ref)
    got = hamming_pairs(a[:, None], b[None, :8])
    np.testing.assert_array_equal(got, _bits(a[:, None], b[None, :8]))
