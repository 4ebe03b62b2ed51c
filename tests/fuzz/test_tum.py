"""Fuzz: TUM trajectory text (``vslam.io.tum.read_tum`` and ``read_trajectory`` on ``.txt``).

Property: a valid value or a VslamError, never another exception; valid files with benign
variations read back exactly, files with one defined defect are refused (tests/support/fuzz.py).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import (
    LogRecorder,
    call_reader,
    check_outcome,
    examples,
    fresh_dir,
    rows_from,
    text_case,
    unit_quaternions,
)
from vslam.io.trajectories import read_trajectory
from vslam.io.tum import read_tum
from vslam.trajectory import Trajectory

HEADER = "# timestamp tx ty tz qx qy qz qw\n"


@st.composite
def tum_file(draw: st.DrawFn) -> tuple[np.ndarray, bytes, str, str]:
    """(truth N×8, file bytes, expectation, description) of one nearly valid TUM file."""
    n = draw(st.integers(1, 6))
    t0 = draw(st.floats(0.0, 2e9, allow_nan=False))
    dt = draw(st.lists(st.floats(1e-3, 10.0), min_size=n, max_size=n))
    stamps = t0 + np.cumsum(dt)
    pos = np.array(draw(st.lists(st.floats(-1e4, 1e4), min_size=3 * n, max_size=3 * n)))
    truth = np.column_stack([stamps, pos.reshape(n, 3), draw(unit_quaternions(n))])
    # strictly increasing after the text round trip (repr is exact, so it is already)
    assert (np.diff(truth[:, 0]) > 0).all()
    data, expect, desc = draw(text_case(rows_from(truth), delimiter=" ", ncols=(8,),
                                        quat_cols=(4, 5, 6, 7), header=HEADER))
    return truth, data, expect, desc


def _same(truth: np.ndarray) -> Callable[[Trajectory], None]:
    """Check that a read trajectory holds exactly the generated rows."""
    def check(traj: Trajectory) -> None:
        np.testing.assert_array_equal(traj.timestamps, truth[:, 0])
        np.testing.assert_array_equal(traj.positions, truth[:, 1:4])
        np.testing.assert_allclose(traj.quaternions, truth[:, 4:8], atol=1e-12)
    return check


@settings(max_examples=examples("tum"))
@given(tum_file(), st.sampled_from(["read_tum", "facade", "facade_forced"]))
def test_fuzz_tum(case: tuple[np.ndarray, bytes, str, str], entry: str) -> None:
    """read_tum / read_trajectory('x.txt') / read_trajectory('tum:x.txt') on one generated file:
    a valid Trajectory (the generated poses when only benign changes were made) or a
    VslamError."""
    truth, data, expect, desc = case
    with fresh_dir() as d:
        path = d / "traj.txt"
        path.write_bytes(data)
        fn = {"read_tum": lambda: read_tum(path),
              "facade": lambda: read_trajectory(path),
              "facade_forced": lambda: read_trajectory(f"tum:{path}")}[entry]
        what = f"{entry} {desc}: {data[:400]!r}"
        if entry == "facade" and expect != "same":
            expect = "either" if expect != "error" else "error"
        event(f"{desc.split()[0]} -> {expect}")
        with LogRecorder() as log:
            result = call_reader(fn, what)
        check_outcome(result, expect, log, what, _same(truth), len(truth))
