"""``vslam.arrays``: each alias is an ndarray of the dtype its name says, ``IntArray`` is what
numpy's index functions return, and library functions annotated with the aliases return arrays
of those dtypes."""

from __future__ import annotations

import typing

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import vslam.arrays as arrays
from vslam.io.synthetic.texture import to_u8
from vslam.trajectory import matrices_to_pq

#: Alias name -> the dtype its name promises (written by hand, not read from the module).
EXPECTED = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "U8": np.uint8,
            "IntArray": np.intp}


def _dtype(alias: object) -> np.dtype:
    """The dtype an ``NDArray[...]`` alias stands for."""
    assert typing.get_origin(alias) is np.ndarray, alias
    (scalar,) = typing.get_args(typing.get_args(alias)[1])
    return np.dtype(scalar)


def test_exports_are_exactly_the_expected_aliases() -> None:
    """``__all__`` names the aliases of the table above, no more, no fewer."""
    assert sorted(arrays.__all__) == sorted(EXPECTED)


@pytest.mark.parametrize(("name", "scalar"), EXPECTED.items())
def test_each_alias_is_an_ndarray_of_its_named_dtype(name: str, scalar: type) -> None:
    """F32 float32, F64 float64, I64 int64, U8 uint8 (width and kind both), IntArray intp."""
    dt = _dtype(getattr(arrays, name))
    assert dt == np.dtype(scalar)
    assert dt.itemsize == np.dtype(scalar).itemsize


def test_intarray_is_what_numpy_index_functions_give() -> None:
    """The comment's claim: ``np.nonzero``/``searchsorted`` (and argsort, flatnonzero) return
    arrays of IntArray's dtype on this platform."""
    want = _dtype(arrays.IntArray)
    x = np.array([3.0, 0.0, 1.0, 2.0])
    for got in (np.nonzero(x)[0], np.searchsorted(np.sort(x), [0.5, 2.5]), np.argsort(x),
                np.flatnonzero(x)):
        assert got.dtype == want


def test_annotated_library_functions_return_the_annotated_dtypes() -> None:
    """``to_u8(F32) -> U8`` and ``matrices_to_pq(F64) -> (F64, F64)`` return what the
    annotations (resolved with ``typing.get_type_hints``) say."""
    img = np.array([[-3.0, 0.4, 254.6, 300.0]], np.float32)
    out = to_u8(img)
    assert out.dtype == _dtype(typing.get_type_hints(to_u8)["return"])
    np.testing.assert_array_equal(out, [[0, 0, 255, 255]])  # rounded and saturated by hand
    mats = np.tile(np.eye(4), (2, 1, 1))
    mats[1, :3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    hints = typing.get_args(typing.get_type_hints(matrices_to_pq)["return"])
    for arr, hint in zip(matrices_to_pq(mats), hints, strict=True):
        assert arr.dtype == _dtype(hint)
