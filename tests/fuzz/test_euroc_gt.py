"""Fuzz: EuRoC ground-truth CSV (``vslam.io.euroc_gt.read_euroc_gt``, ``read_trajectory`` on
``.csv`` and ``euroc:``): integer-nanosecond stamps, ``w x y z`` quaternions, extra columns.

Property: a valid value or a VslamError, never another exception; benign variations read back
the generated poses; one defined defect is refused (seconds stamps among them).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import (
    LogRecorder,
    call_reader,
    check_outcome,
    examples,
    fresh_dir,
    text_case,
    unit_quaternions,
)
from vslam.errors import FormatError
from vslam.io.euroc_gt import read_euroc_gt
from vslam.io.trajectories import read_trajectory
from vslam.trajectory import Trajectory

HEADER = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],"
          "q_RS_y [],q_RS_z []\n")


@st.composite
def euroc_case(draw: st.DrawFn) -> tuple[list[int], np.ndarray, bytes, str, str]:
    """(ns stamps, N×7 truth [p, qwxyz], bytes, expectation, description)."""
    n = draw(st.integers(1, 6))
    t0 = draw(st.integers(0, 2_000_000_000_000_000_000))
    steps = draw(st.lists(st.integers(1, 10**10), min_size=n, max_size=n))
    ns = [t0 + int(s) for s in np.cumsum(steps).tolist()]
    pos = np.array(draw(st.lists(st.floats(-1e4, 1e4), min_size=3 * n, max_size=3 * n)))
    wxyz = np.roll(draw(unit_quaternions(n)), 1, axis=1)
    truth = np.column_stack([pos.reshape(n, 3), wxyz])
    extra = draw(st.integers(0, 9))  # velocities/biases of state_groundtruth_estimate0
    rows = [[str(t), *(repr(float(v)) for v in row), *(["0.5"] * extra)]
            for t, row in zip(ns, truth, strict=True)]
    ncols = tuple(range(8, 40))
    data, expect, desc = draw(text_case(rows, delimiter=",", ncols=ncols,
                                        quat_cols=(4, 5, 6, 7), header=HEADER))
    if draw(st.integers(0, 9)) == 0:  # stamps written in seconds with a fraction
        secs = [f"{t / 1e9:.6f}" for t in ns]
        text = "".join(",".join([s, *r[1:]]) + "\n" for s, r in zip(secs, rows, strict=True))
        data, desc = text.encode(), "seconds stamps"
        frac = any(float(x) != round(float(x)) for x in secs)
        expect = "error" if frac and max(float(x) for x in secs) < 1e12 else "either"
    # float64 keeps ns stamps exactly only below 2**53; above, two stamps may merge
    if expect == "same" and len({float(t) for t in ns}) < n:
        expect = "warn"
    return ns, truth, data, expect, desc


def _same(ns: list[int], truth: np.ndarray) -> Callable[[Trajectory], None]:
    """Check the read trajectory against the generated rows (stamps: float(ns) / 1e9)."""
    def check(traj: Trajectory) -> None:
        np.testing.assert_array_equal(traj.timestamps, [float(t) / 1e9 for t in ns])
        np.testing.assert_array_equal(traj.positions, truth[:, :3])
        np.testing.assert_allclose(traj.quaternions, np.roll(truth[:, 3:], -1, axis=1),
                                   atol=1e-12)
    return check


@settings(max_examples=examples("euroc"))
@given(euroc_case(), st.sampled_from(["reader", "facade_csv", "facade_forced"]))
def test_fuzz_euroc_gt(case: tuple[list[int], np.ndarray, bytes, str, str], entry: str) -> None:
    """One generated EuRoC CSV: a valid Trajectory (the generated one when only benign changes
    were made) or a VslamError, whichever entry point reads it."""
    ns, truth, data, expect, desc = case
    with fresh_dir() as d:
        path = d / "data.csv"
        path.write_bytes(data)
        fn: Callable[[], Trajectory] = {
            "reader": partial(read_euroc_gt, path),
            "facade_csv": partial(read_trajectory, path),
            "facade_forced": partial(read_trajectory, f"euroc:{path}"),
        }[entry]
        what = f"{entry} {desc}: {data[:400]!r}"
        event(f"{desc.split(' [')[0].split(' row')[0]} -> {expect}")
        with LogRecorder() as log:
            result = call_reader(fn, what)
        check_outcome(result, expect, log, what, _same(ns, truth), len(truth))


def test_regression_inputs_the_fuzzing_found(tmp_path: Path) -> None:
    """A whitespace-only line in a CSV (numpy reads it as a one-field row; once refused with
    'cannot parse') is skipped; numbers Python's float() takes but numpy's parser does not
    (``1_0``, non-ASCII digits) are refused naming line and column; a changed column count
    is named at its line."""
    row = "1000000000,1.5,0.0,0.0,1.0,0.0,0.0,0.0\n"
    path = tmp_path / "gt.csv"
    path.write_text(HEADER + row + "   \n" + row.replace("1000000000", "2000000000", 1))
    traj = read_euroc_gt(path)
    np.testing.assert_array_equal(traj.timestamps, [1.0, 2.0])
    np.testing.assert_array_equal(traj.positions[:, 0], [1.5, 1.5])
    for bad, where in ((row.replace("1.5", "1_5"), "line 3: column 2"),
                       (row.replace("1.5", "١٫٥"), "line 3: column 2"),
                       (row.rstrip("\n") + ",0.5\n", "line 3: 9 columns")):
        path.write_text(HEADER + "  \n" + bad + row.replace("1000000000", "2000000000", 1)
                        if "columns" not in where else HEADER + row + bad)
        result = call_reader(partial(read_euroc_gt, path), bad)
        assert isinstance(result, FormatError) and where in str(result), (bad, result)
