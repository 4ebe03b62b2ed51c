"""Fuzz: KITTI pose files (``vslam.io.kitti_poses.read_kitti_poses``), with and without a times
file (explicit, ``<stem>_times.txt`` found next to it, or ``kitti:FILE#TIMES``).

Property: a valid value or a VslamError, never another exception; benign variations read back
the generated poses; one defined defect (in the poses or in the times file) is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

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
from vslam.io.kitti_poses import read_kitti_poses
from vslam.io.trajectories import read_trajectory
from vslam.trajectory import Trajectory


@st.composite
def kitti_case(draw: st.DrawFn) -> dict[str, object]:
    """Generated poses (N×3×4), stamps, and the bytes of a poses file and a times file, one of
    which may carry one mutation."""
    n = draw(st.integers(1, 6))
    rot = Rotation.from_quat(draw(unit_quaternions(n))).as_matrix()
    t = np.array(draw(st.lists(st.floats(-1e4, 1e4), min_size=3 * n, max_size=3 * n)))
    mats = np.concatenate([rot, t.reshape(n, 3, 1)], axis=2)
    stamps = np.cumsum(draw(st.lists(st.floats(1e-3, 5.0), min_size=n, max_size=n)))
    bad_rot = draw(st.sampled_from([None, None, None, None, "scale", "mirror"]))
    pose_rows = rows_from(mats.reshape(n, 12))
    times_rows = rows_from(stamps.reshape(n, 1))
    mode = draw(st.sampled_from(["none", "explicit", "stem", "fragment"]))
    target = draw(st.sampled_from(["poses", "times"])) if mode != "none" else "poses"
    expect_rot = "same"
    if bad_rot is not None:
        r = draw(st.integers(0, n - 1))
        if bad_rot == "scale":  # one rotation row scaled: not orthonormal
            for k in (0, 1, 2):
                pose_rows[r][k] = repr(float(mats[r, 0, k]) * 1.01)
        else:  # one column negated: det = -1
            for k in (0, 1, 2):
                pose_rows[r][4 * k] = repr(-float(mats[r, k, 0]))
        expect_rot = "error"
    if target == "poses":
        pdata, expect, desc = draw(text_case(pose_rows, delimiter=" ", ncols=(12,),
                                             stamp_col=None))
        tdata = "".join(f"{r[0]}\n" for r in times_rows).encode()
        if mode != "none" and expect in ("warn", "either") and "row" in desc:
            expect = "either"  # a row more or fewer no longer matches the times file
        if mode != "none" and desc.startswith("dup_row"):
            expect = "error"
    else:
        pdata = "".join(" ".join(r) + "\n" for r in pose_rows).encode()
        tdata, expect, desc = draw(text_case(times_rows, delimiter=" ", ncols=(1,),
                                             stamp_col=0))
        desc = "times " + desc
        if desc.startswith("times dup_row"):
            expect = "error"  # one stamp more than poses
    if expect_rot == "error" and expect != "error":
        expect = "either" if expect == "either" else "error"
        desc += f" +rotation {bad_rot}"
    return {"mats": mats, "stamps": stamps, "poses": pdata, "times": tdata, "mode": mode,
            "expect": expect, "desc": desc}


def _same(case: dict[str, object]) -> Callable[[Trajectory], None]:
    """Check that the read trajectory holds the generated poses (and stamps when timed)."""
    mats = np.asarray(case["mats"])
    stamps = np.asarray(case["stamps"])

    def check(traj: Trajectory) -> None:
        np.testing.assert_array_equal(traj.positions, mats[:, :, 3])
        np.testing.assert_allclose(traj.matrices()[:, :3, :3], mats[:, :, :3], atol=1e-9)
        want = np.arange(len(mats), dtype=float) if case["mode"] == "none" else stamps
        np.testing.assert_array_equal(traj.timestamps, want)
        assert getattr(traj, "index_stamps", None) is (case["mode"] == "none")
    return check


@settings(max_examples=examples("kitti"))
@given(kitti_case(), st.booleans())
def test_fuzz_kitti_poses(case: dict[str, object], facade: bool) -> None:
    """read_kitti_poses (or read_trajectory) on generated poses/times files: a valid Trajectory
    (the generated one when only benign changes were made) or a VslamError."""
    with fresh_dir() as d:
        poses = d / "poses.txt"
        poses.write_bytes(case["poses"])  # type: ignore[arg-type]
        mode = case["mode"]
        times: Path | None = None
        if mode == "stem":
            times = d / "poses_times.txt"
        elif mode in ("explicit", "fragment"):
            times = d / "times.txt"
        if times is not None:
            times.write_bytes(case["times"])  # type: ignore[arg-type]
        if mode == "fragment" or (facade and mode == "explicit"):
            fn: Callable[[], Trajectory] = partial(read_trajectory, f"kitti:{poses}#{times}")
        elif facade:
            fn = partial(read_trajectory, f"kitti:{poses}")
        else:
            fn = partial(read_kitti_poses, poses, times if mode == "explicit" else None)
        expect = str(case["expect"])
        what = (f"{case['desc']} mode={mode} facade={facade}: poses={case['poses']!r:.300} "
                f"times={case['times']!r:.200}")
        event(f"{str(case['desc']).split(' [')[0].split(' row')[0]} -> {expect}")
        with LogRecorder() as log:
            result = call_reader(fn, what)
        check_outcome(result, expect, log, what, _same(case), len(np.asarray(case["mats"])))
