"""Adversarial review of the trajectory metrics (association, alignment, APE/RPE, KITTI drift,
``vslam eval``): inputs where a number could come out wrong without a word.

Each ``xfail(strict=True)`` test demonstrates a bug in today's code against an independent
truth (a rigid copy has zero error; the same poses in another row order have the same error;
stamps written next to a file are the poses' times); the passing tests pin behaviour that the
other test files do not cover yet.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.cli.main import main
from vslam.errors import AlignmentError, AssociationError
from vslam.io.kitti_poses import read_kitti_poses, write_kitti_poses
from vslam.io.trajectories import write_trajectory
from vslam.metrics import (
    AssociationSettings,
    align_trajectory,
    ape,
    associate,
    kitti_segment_errors,
    pairs_by_index,
    rpe,
    rpe_errors,
)
from vslam.trajectory import Trajectory

G = Rotation.from_rotvec([0.2, -0.3, 0.5])
DIAG = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
OFFSET = np.array([100.3, -52.1, 7.7])


def _diagonal_line(n: int = 20) -> Trajectory:
    """Poses 0.7 m apart on a straight line along (1, 2, 3)/√14, varied orientations."""
    p = np.arange(n)[:, None] * 0.7 * DIAG + OFFSET
    q = Rotation.from_rotvec(np.random.default_rng(0).normal(0, 0.3, (n, 3))).as_quat()
    return Trajectory(np.arange(n) * 0.1, p, q, name="line")


def _rigid_copy(t: Trajectory) -> Trajectory:
    """``t`` moved by the fixed rigid transform G (so SE(3)/Sim(3) alignment can undo it)."""
    return t.transform(G.as_matrix(), [1.0, 2.0, 3.0]).with_name("est")


def _parabola(stamps: list[float] | np.ndarray) -> Trajectory:
    """Pose at time t: position (t, t², 0), yaw 0.1·t (curved, so a chord is not the path)."""
    t = np.asarray(stamps, dtype=float)
    return Trajectory(t, np.column_stack([t, t**2, np.zeros_like(t)]),
                      Rotation.from_euler("z", 0.1 * t[:, None]).as_quat())


def _wiggly(n: int = 30, t0: float = 50.0) -> Trajectory:
    """A curved path with identity orientations, stamps 0.1 s apart from ``t0``."""
    k = np.arange(n, dtype=float)
    p = np.column_stack([k, np.sin(k), 0.1 * k])
    return Trajectory(t0 + 0.1 * k, p, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


# ---------------------------------------------------------------- alignment degeneracy
@pytest.mark.parametrize("method", ["se3", "sim3"])
def test_a_straight_line_off_the_axes_is_refused_like_one_along_x(method: str) -> None:
    """A rigid copy of a straight diagonal line: rotation about the line is undetermined, so
    a rotation APE must be refused (as it is for a line along x); it was ~4.4° of noise."""
    ref = _diagonal_line()
    est = _rigid_copy(ref)
    with pytest.raises(AlignmentError, match="degenerate"):
        ape(ref, est, align=method, relation="rot-deg")


@pytest.mark.parametrize("method", ["se3", "sim3"])
def test_position_ape_on_a_straight_line_is_computed_and_flagged(method: str) -> None:
    """Position errors do not depend on the twist about a straight reference: the rigid copy
    aligns to 0 m (the twist-free fit) and the result says the twist was not determined."""
    ref = _diagonal_line()
    res = ape(ref, _rigid_copy(ref), align=method, relation="trans")
    assert res.stats.max < 1e-9
    assert any("straight line" in w for w in res.warnings)
    assert "warnings" in res.to_json()


def test_n_to_align_over_a_straight_start_is_refused() -> None:
    """First 10 poses on a diagonal line, then a turn; est is an exact rigid copy. Aligning on
    the first 10 cannot fix the roll about the line: refuse, not report up to 5.8 m APE."""
    k = np.arange(30.0)[:, None]
    p = np.where(k < 10, k * DIAG, 9 * DIAG + (k - 9) * np.array([0.0, 1.0, 0.0])) + OFFSET
    ref = Trajectory(k[:, 0] * 0.1, p, np.tile([0.0, 0.0, 0.0, 1.0], (30, 1)))
    with pytest.raises(AlignmentError, match="degenerate"):
        ape(ref, _rigid_copy(ref), align="se3", n_to_align=10)


def test_a_tilted_planar_path_is_aligned_exactly() -> None:
    """Rank 2 (a circle in a tilted plane) is enough for Umeyama: the rigid copy is undone
    exactly, positions and orientations (Umeyama's det sign correction on planar data)."""
    a = np.linspace(0.0, 2 * np.pi, 40, endpoint=False)
    tilt = Rotation.from_rotvec([0.4, 0.1, 0.0])
    p = tilt.apply(np.column_stack([3 * np.cos(a), 2 * np.sin(a), np.zeros_like(a)]))
    q = Rotation.from_rotvec(np.random.default_rng(2).normal(0, 0.5, (40, 3))).as_quat()
    ref = Trajectory(np.arange(40) * 0.1, p, q)
    est = _rigid_copy(ref)
    _, al = align_trajectory(est, ref, "se3")
    np.testing.assert_allclose(al.rotation, G.inv().as_matrix(), atol=1e-10)
    assert ape(ref, est, align="se3", relation="rot-deg").stats.max < 1e-6
    assert ape(ref, est, align="sim3").scale == pytest.approx(1.0, rel=1e-12)


# ---------------------------------------------------------------- association
def test_interpolation_does_not_depend_on_the_row_order_of_the_reference() -> None:
    """The same reference poses with one row out of order must give the same interpolated
    APE (0.25 m each: est lies on the parabola, ref is interpolated along its chords)."""
    est = _parabola([2.5, 3.5, 5.5, 7.5])
    s = AssociationSettings(max_diff=0.6, method="interpolate")
    in_order = ape(_parabola(range(10)), est, association=s).errors
    np.testing.assert_allclose(in_order, 0.25, rtol=1e-12)
    shuffled = _parabola([0, 1, 2, 8, 3, 4, 5, 6, 7, 9])
    np.testing.assert_allclose(ape(shuffled, est, association=s).errors, in_order, rtol=1e-12)


def test_two_stampless_kitti_files_of_unequal_length_are_refused(tmp_path: Path) -> None:
    """evo (and ``vslam eval``) need equal lengths to pair KITTI files by index; the API's
    default association silently pairs pose k with k (here: APE 5 m for identical paths)."""
    full = _wiggly(20).with_timestamps(np.arange(20.0))
    write_kitti_poses(full, tmp_path / "gt.txt")
    write_kitti_poses(full[5:].with_timestamps(np.arange(15.0)), tmp_path / "est.txt")
    gt, est = read_kitti_poses(tmp_path / "gt.txt"), read_kitti_poses(tmp_path / "est.txt")
    with pytest.raises(AssociationError, match="equal lengths"):
        ape(gt, est)


@pytest.mark.parametrize("method", ["nearest", "interpolate"])
def test_offset_sign_when_the_estimate_is_the_longer_side(method: str) -> None:
    """est has more poses than ref and runs 0.3 s behind: --t-offset 0.3 pairs each ref pose
    with the est pose of the same motion (APE 0), on the est-longer branch of associate."""
    ref = _parabola(np.arange(0.0, 6.0, 0.5))
    est_t = np.arange(0.0, 6.0, 0.1)
    est = Trajectory(est_t - 0.3, _parabola(est_t).positions, _parabola(est_t).quaternions)
    s = AssociationSettings(max_diff=0.01, t_offset=0.3, method=method)  # type: ignore[arg-type]
    a = associate(ref, est, s)
    assert len(a) == len(ref) and len(est) > len(ref)
    np.testing.assert_allclose(a.est.positions, a.ref.positions, atol=1e-9)
    assert ape(ref, est, association=s).stats.max < 1e-9


# ---------------------------------------------------------------- metrics on their own
@pytest.mark.parametrize("fn", ["rpe_errors", "kitti_segment_errors"])
def test_unequal_lengths_are_refused_like_ape_errors(fn: str) -> None:
    """Both take *associated* trajectories; a 30-pose ref against a 40-pose est is a caller
    bug that ape_errors catches and these two turn into statistics."""
    ref, est = _wiggly(30), _wiggly(40)
    with pytest.raises(AssociationError, match="equal lengths"):
        if fn == "rpe_errors":
            rpe_errors(ref, est, pairs_by_index(30, 1))
        else:
            kitti_segment_errors(ref, est, lengths=(5.0,), step=1)


def test_quaternion_sign_flips_change_no_metric() -> None:
    """q and −q are one rotation: flipping the sign of every other quaternion of the estimate
    changes no APE/RPE value and no angle-based RPE pair."""
    rng = np.random.default_rng(4)
    ref = _wiggly(40)
    ref = Trajectory(ref.timestamps, ref.positions,
                     Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.1, (40, 3)), 0)).as_quat())
    noise = Rotation.from_rotvec(rng.normal(0, 0.02, (40, 3)))
    est = Trajectory(ref.timestamps, ref.positions + rng.normal(0, 0.05, (40, 3)),
                     (ref.rotations * noise).as_quat())
    flip = np.where(np.arange(40) % 2 == 0, 1.0, -1.0)[:, None]
    flipped = Trajectory(est.timestamps, est.positions, est.quaternions * flip)
    for relation in ("rot-deg", "rot-part", "full"):
        np.testing.assert_allclose(ape(ref, flipped, relation=relation, align="se3").errors,
                                   ape(ref, est, relation=relation, align="se3").errors,
                                   rtol=1e-9, atol=1e-12)
    for all_pairs in (False, True):
        a = rpe(ref, est, relation="rot-deg", delta=20.0, unit="deg", all_pairs=all_pairs)
        b = rpe(ref, flipped, relation="rot-deg", delta=20.0, unit="deg", all_pairs=all_pairs)
        np.testing.assert_array_equal(a.pairs, b.pairs)
        np.testing.assert_allclose(a.errors, b.errors, rtol=1e-9, atol=1e-12)


def test_metre_pairs_of_a_sim3_aligned_estimate_use_the_rescaled_path() -> None:
    """A half-size estimate, Sim(3)-aligned, is the reference again: δ = 2 m pairs are those of
    the reference's path (evo picks pairs on the aligned estimate) and every error is 0."""
    ref = _wiggly(40)
    est = Trajectory(ref.timestamps, 0.5 * ref.positions, ref.quaternions)
    res = rpe(ref, est, delta=2.0, unit="m", align="sim3")
    want = rpe(ref, ref, delta=2.0, unit="m")
    np.testing.assert_array_equal(res.pairs, want.pairs)
    assert res.scale == pytest.approx(2.0, rel=1e-12) and res.stats.max < 1e-9


# ---------------------------------------------------------------- vslam eval
def test_two_kitti_files_with_times_files_are_paired_by_time(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    """est lost the first frame and has one more at the end; both KITTI files carry their
    stamps in ``<stem>_times.txt`` (written by write_trajectory): the right pairing is by time,
    29 pairs with APE 0, as the same poses give as TUM; by index it is ~1.2 m."""
    ref = _wiggly(30)
    est = Trajectory(np.r_[ref.timestamps[1:], ref.timestamps[-1] + 0.1],
                     np.r_[ref.positions[1:], ref.positions[-1:] + np.array([1.0, 0.0, 0.0])],
                     ref.quaternions)
    for name, t in (("gt", ref), ("est", est)):
        write_trajectory(t, tmp_path / f"{name}.kitti")
        write_trajectory(t, tmp_path / f"{name}.tum")
    assert (tmp_path / "gt_times.txt").is_file() and (tmp_path / "est_times.txt").is_file()
    docs = {}
    for ext in ("tum", "kitti"):
        assert main(["eval", "ape", str(tmp_path / f"gt.{ext}"), str(tmp_path / f"est.{ext}"),
                     "--json", "-"]) == 0
        docs[ext] = json.loads(capsys.readouterr().out)
    assert docs["tum"]["pairs"] == 29 and docs["tum"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    assert docs["kitti"]["pairs"] == 29
    assert docs["kitti"]["rmse"] == pytest.approx(0.0, abs=1e-6)


def _strict_json(text: str) -> object:
    """json.loads refusing NaN/Infinity (not JSON: jq, JavaScript and most parsers reject it)."""
    def refuse(const: str) -> object:
        raise ValueError(f"non-standard JSON constant {const}")
    return json.loads(text, parse_constant=refuse)


def test_kitti_drift_json_is_valid_json_on_a_short_path(tmp_path: Path) -> None:
    """A 299 m path has no 300..800 m segments; their per-length values must be null (or
    absent), not NaN, so that any JSON parser can read the file."""
    n = 300
    p = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.zeros(n)])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    write_trajectory(Trajectory(np.arange(n) * 0.1, p, q), tmp_path / "g.tum")
    write_trajectory(Trajectory(np.arange(n) * 0.1, 1.01 * p, q), tmp_path / "e.tum")
    out = tmp_path / "o.json"
    assert main(["eval", "kitti-drift", str(tmp_path / "g.tum"), str(tmp_path / "e.tum"),
                 "--json", str(out)]) == 0
    doc = _strict_json(out.read_text())
    assert isinstance(doc, dict) and doc["per_length"][0]["segments"] > 0
