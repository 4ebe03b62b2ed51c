"""Bad-input corpus of ``vslam eval`` / ``vslam info`` and the CLI frame (issue 13, part A).

Every case must end in one ``vslam: error: ...`` line naming the file or field and what was
expected, exit code 2, no traceback and no numpy RuntimeWarning (``tests/support/bad_input.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.conftest import SHARED_DATA
from tests.support.bad_input import Case, check_case
from vslam.io.bag_poses import write_bag_trajectory
from vslam.io.trajectories import write_trajectory
from vslam.trajectory import Trajectory

SHARED_OR_NONE = SHARED_DATA if SHARED_DATA.is_dir() else None


def _traj(n: int = 50, t0: float = 100.0, seed: int = 0) -> Trajectory:
    """A random-walk trajectory at 10 Hz."""
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    return Trajectory(t0 + 0.1 * np.arange(n), p,
                      Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3))).as_quat())


def _files(tmp: Path) -> None:
    """a.tum (stamped), k.txt (KITTI, no times file), still.tum (motionless), empty/ (folder),
    garbage.bin / garbage.bag (random bytes), cut.bag (a bag cut in half), jdir/ (folder),
    comments.tum (no data rows), short_times.txt (3 stamps for 50 poses)."""
    t = _traj()
    write_trajectory(t, tmp / "a.tum")
    write_trajectory(t.with_timestamps(np.arange(50.0)), tmp / "k.txt", fmt="kitti")
    n = 20
    write_trajectory(Trajectory(100 + 0.1 * np.arange(n), np.zeros((n, 3)),
                                np.tile([0, 0, 0, 1.0], (n, 1))), tmp / "still.tum")
    (tmp / "empty").mkdir()
    (tmp / "jdir").mkdir()
    rng = np.random.default_rng(3)
    (tmp / "garbage.bin").write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    (tmp / "garbage.bag").write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    write_bag_trajectory(_traj(n=400), tmp / "full.bag", "/gt")
    data = (tmp / "full.bag").read_bytes()
    (tmp / "cut.bag").write_bytes(data[: len(data) // 2])
    (tmp / "comments.tum").write_text("# only a comment\n\n")
    (tmp / "short_times.txt").write_text("0\n0.1\n0.2\n")


def _case(name: str, argv: str, *expect: str, shared: bool = False) -> Case:
    """A case whose argv is a space-separated string (paths never contain spaces here)."""
    return Case(name=name, argv=argv.split(), expect=expect, setup=_files, needs_shared=shared,
                tags=("eval",))


A, K = "{tmp}/a.tum", "{tmp}/k.txt"
CASES: list[Case] = [
    # stamp-less KITTI against a stamped trajectory: refused, whatever the order or metric
    _case("kitti_stampless_vs_tum", f"eval ape {K} {A} --align se3", "k.txt", "#TIMES",
          "without timestamps"),
    _case("tum_vs_kitti_stampless_rpe", f"eval rpe {A} {K}", "k.txt", "kitti:"),
    _case("kitti_stampless_vs_tum_drift", f"eval kitti-drift {K} {A}", "k.txt", "TUM file"),
    _case("kitti_stampless_vs_tum_interpolate", f"eval ape {K} {A} --interpolate", "k.txt"),
    _case("shared_kitti_clip_vs_tum", "eval ape {shared}/kitti_clip/poses/90.txt " + A,
          "90.txt", "#TIMES", shared=True),
    _case("kitti_times_length_mismatch", f"eval ape kitti:{K}#{{tmp}}/short_times.txt {A}",
          "short_times.txt", "3 stamps for 50 poses"),
    # bags that are not bags
    _case("bag_empty_folder", f"eval ape {A} bag:{{tmp}}/empty#/x", "empty", "metadata.yaml"),
    _case("bag_garbage_bin", f"eval ape {A} bag:{{tmp}}/garbage.bin#/x", "garbage.bin",
          "not a ROS bag"),
    _case("bag_garbage_bag", f"eval ape {A} bag:{{tmp}}/garbage.bag#/x", "garbage.bag",
          "cannot open as a ROS bag"),
    _case("bag_truncated", f"eval ape {A} bag:{{tmp}}/cut.bag#/gt", "cut.bag"),
    _case("bag_missing", f"eval ape {A} bag:{{tmp}}/none.bag#/x", "none.bag", "not found"),
    _case("info_bag_garbage_bin", "info bag:{tmp}/garbage.bin", "garbage.bin", "not a ROS bag"),
    _case("info_bag_empty_folder", "info bag:{tmp}/empty", "empty", "metadata.yaml"),
    _case("info_bag_garbage_bag", "info bag:{tmp}/garbage.bag", "garbage.bag"),
    # numbers that are not numbers, or out of range
    _case("rpe_delta_nan", f"eval rpe {A} {A} --delta nan", "--delta", "positive"),
    _case("rpe_delta_inf_m", f"eval rpe {A} {A} --delta inf --unit m", "--delta", "positive"),
    _case("rpe_delta_negative", f"eval rpe {A} {A} --delta -2", "--delta", "positive"),
    _case("rpe_delta_fraction_frames", f"eval rpe {A} {A} --delta 1.5", "integer for frames"),
    _case("rpe_delta_not_a_number", f"eval rpe {A} {A} --delta abc", "argument --delta",
          "invalid float value: 'abc'"),
    _case("rpe_delta_tol_negative", f"eval rpe {A} {A} --unit m --all-pairs --delta-tol -0.1",
          "--delta-tol", ">= 0"),
    _case("rpe_delta_tol_nan", f"eval rpe {A} {A} --unit m --delta-tol nan", "--delta-tol"),
    _case("rpe_delta_beyond_half_turn", f"eval rpe {A} {A} --unit deg --delta 270",
          "half turn"),
    _case("t_max_diff_nan", f"eval ape {A} {A} --t-max-diff nan", "--t-max-diff", "finite"),
    _case("t_max_diff_negative", f"eval ape {A} {A} --t-max-diff -0.01", "--t-max-diff"),
    _case("t_offset_inf", f"eval ape {A} {A} --t-offset inf", "--t-offset", "finite"),
    _case("n_to_align_zero", f"eval ape {A} {A} --n-to-align 0", "--n-to-align", ">= 1"),
    _case("align_unknown", f"eval ape {A} {A} --align affine", "argument --align",
          "invalid choice"),
    _case("relation_unknown", f"eval rpe {A} {A} --relation yaw", "argument --relation"),
    # degenerate trajectories
    _case("sim3_of_motionless", "eval ape {tmp}/still.tum {tmp}/still.tum --align sim3",
          "degenerate"),
    _case("rpe_metres_on_motionless", "eval rpe {tmp}/still.tum {tmp}/still.tum --unit m",
          "no pose pairs"),
    _case("no_data_rows", f"eval ape {A} {{tmp}}/comments.tum", "comments.tum", "no data rows"),
    # output paths
    _case("json_is_a_folder", f"eval ape {A} {A} --json {{tmp}}/jdir", "jdir", "is a folder"),
    _case("json_under_a_file", f"eval ape {A} {A} --json {{tmp}}/a.tum/x.json", "a.tum",
          "expected a folder"),
    # the CLI frame (argparse's own errors are one line too)
    _case("missing_arguments", "eval ape", "required", "REF"),
    _case("missing_metric", "eval", "required", "METRIC"),
    _case("unknown_command", "bogus", "invalid choice", "'bogus'"),
    _case("unknown_option", f"eval ape {A} {A} --frobnicate", "unrecognized arguments"),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_input(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    check_case(case, tmp_path, SHARED_OR_NONE, capsys)
