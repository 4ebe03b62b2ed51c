"""Timestamp association of two trajectories, equal to evo's nearest-stamp matching.

Each stamp of the trajectory with fewer poses (the estimate on ties) is paired with the nearest
stamp of the other when ``|Δt| ≤ max_diff`` (many-to-one allowed, not one-to-one); ``t_offset``
is added to the estimate's stamps for matching only. ``interpolate`` keeps the same matches but
resamples the longer trajectory at the shorter one's stamps (linear position, slerp rotation,
clamped at the ends, like evo's ``--sync_method interpolation``). ``index`` pairs poses by
index, as evo does for KITTI files, which carry no stamps.

Two guards against a silently wrong metric: a stamp-less KITTI file (index stamps 0..N−1) is
never paired *by time* with a stamped trajectory (AssociationError: give its times file), and
an association that pairs under half of the shorter trajectory logs a warning that is also kept
in :attr:`Association.warnings` (and so in the metric's JSON).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.arrays import IntArray
from vslam.errors import AssociationError
from vslam.io.kitti_poses import is_stampless
from vslam.metrics.raw import take
from vslam.trajectory import Trajectory

__all__ = [
    "Association",
    "AssociationSettings",
    "associate",
    "interpolate_trajectory",
    "matching_time_indices",
]

log = logging.getLogger(__name__)

_CHUNK = 2048


@dataclass(frozen=True)
class AssociationSettings:
    """How to pair poses: max |Δt| (s), offset added to the estimate's stamps, and method."""

    max_diff: float = 0.01
    t_offset: float = 0.0
    method: Literal["nearest", "interpolate", "index"] = "nearest"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_diff) and self.max_diff >= 0):
            raise AssociationError(f"--t-max-diff must be a finite number of seconds >= 0, got "
                                   f"{self.max_diff}")
        if not np.isfinite(self.t_offset):
            raise AssociationError(f"--t-offset must be a finite number of seconds, got "
                                   f"{self.t_offset}")
        if self.method not in ("nearest", "interpolate", "index"):
            raise AssociationError(f"unknown association method {self.method!r}, expected "
                                   "nearest, interpolate or index")


@dataclass(frozen=True, eq=False)
class Association:
    """Equal-length paired trajectories and the indices into the originals they came from.

    With ``interpolate`` the longer side is resampled, so its indices are the left neighbour of
    each interpolated stamp.
    """

    ref: Trajectory
    est: Trajectory
    ref_indices: IntArray
    est_indices: IntArray
    #: Warnings about the pairing (e.g. under half of the shorter trajectory paired).
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.ref)


def _linear_match(s1: NDArray[np.float64], s2: NDArray[np.float64], max_diff: float
                  ) -> tuple[IntArray, IntArray]:
    """Unsorted s2: nearest by full search (first index among equal distances), chunked."""
    i1: list[IntArray] = []
    i2: list[IntArray] = []
    for a in range(0, s1.size, _CHUNK):
        block = s1[a:a + _CHUNK]
        diffs = np.abs(s2[None, :] - block[:, None])
        best = np.argmin(diffs, axis=1)
        ok = diffs[np.arange(block.size), best] <= max_diff
        i1.append(np.nonzero(ok)[0] + a)
        i2.append(best[ok])
    return (np.concatenate(i1).astype(np.intp) if i1 else np.zeros(0, np.intp),
            np.concatenate(i2).astype(np.intp) if i2 else np.zeros(0, np.intp))


def matching_time_indices(
    stamps_1: NDArray[np.float64],
    stamps_2: NDArray[np.float64],
    max_diff: float = 0.01,
    offset_2: float = 0.0,
) -> tuple[IntArray, IntArray]:
    """Indices (i1, i2) pairing each stamp of ``stamps_1`` with its nearest in ``stamps_2 +
    offset_2`` within ``max_diff``; ties go to the earlier stamp (evo's rule), vectorised."""
    s1 = np.asarray(stamps_1, dtype=np.float64)
    s2 = np.asarray(stamps_2, dtype=np.float64) + offset_2
    if s1.size == 0 or s2.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    if not np.all(np.diff(s2) >= 0):
        log.warning("timestamps are not sorted: using linear nearest-stamp search")
        return _linear_match(s1, s2, max_diff)
    in_range = (s1 >= s2[0] - max_diff) & (s1 <= s2[-1] + max_diff)
    # upper neighbour: first stamp > s1 (none past the end); lower: the last stamp <= s1
    raw = np.searchsorted(s2, s1, side="right")
    idx = np.minimum(raw, s2.size - 1)
    diff_ub = np.where(raw < s2.size, s2[idx] - s1, np.inf)
    prev = np.maximum(raw - 1, 0)
    diff_lb = np.where(raw > 0, s1 - s2[prev], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = in_range & (take_ub | take_lb)
    best = np.where(take_ub, idx, prev)
    return np.nonzero(ok)[0].astype(np.intp), best[ok].astype(np.intp)


def interpolate_trajectory(traj: Trajectory, stamps: NDArray[np.float64]) -> tuple[Trajectory,
                                                                                    IntArray]:
    """``traj`` at ``stamps``: linear positions, slerp rotations, clamped to the end poses.

    Returns the resampled trajectory and the left-neighbour index of each stamp.
    """
    n = len(traj)
    if n < 2:
        raise AssociationError(f"{traj.name or 'trajectory'}: cannot interpolate {n} pose(s)")
    t = np.asarray(stamps, dtype=np.float64).reshape(-1)
    idx = np.clip(np.searchsorted(traj.timestamps, t, side="left"), 1, n - 1)
    t0, t1 = traj.timestamps[idx - 1], traj.timestamps[idx]
    dt = t1 - t0
    frac = np.where(dt > 0, (t - t0) / np.where(dt > 0, dt, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    p = traj.positions[idx - 1] + frac[:, None] * (traj.positions[idx] - traj.positions[idx - 1])
    r0 = Rotation.from_quat(traj.quaternions[idx - 1])
    r1 = Rotation.from_quat(traj.quaternions[idx])
    step = (r0.inv() * r1).as_rotvec()
    q = (r0 * Rotation.from_rotvec(step * frac[:, None])).as_quat()
    return Trajectory(t, p, q, traj.name), (idx - 1).astype(np.intp)


def _magnitude_hint(ref: Trajectory, est: Trajectory) -> str:
    """A hint when one side's stamps are ~1e9 times the other's (ns vs s)."""
    a = float(np.median(np.abs(ref.timestamps))) if len(ref) else 0.0
    b = float(np.median(np.abs(est.timestamps))) if len(est) else 0.0
    if min(a, b) > 0 and max(a, b) / min(a, b) > 1e6:
        return "; one side looks like nanoseconds and the other like seconds"
    return ""


#: An association pairing fewer than this fraction of the shorter trajectory warns.
MIN_PAIRED_FRACTION = 0.5


def _check_stamped(ref: Trajectory, est: Trajectory, rname: str, ename: str) -> None:
    """AssociationError when exactly one side has made-up index stamps (KITTI without times)."""
    ref_less, est_less = is_stampless(ref), is_stampless(est)
    if ref_less == est_less:
        return
    name, other = (rname, ename) if ref_less else (ename, rname)
    raise AssociationError(
        f"{name}: KITTI poses without timestamps cannot be paired by time with {other}; "
        f"give its times file as kitti:{name}#TIMES, or a TUM file"
    )


def _coverage_warnings(n_paired: int, ref: Trajectory, est: Trajectory, rname: str,
                       ename: str) -> tuple[str, ...]:
    """A warning (logged and returned) when under half of the shorter trajectory is paired."""
    n_short = min(len(ref), len(est))
    if n_short == 0 or n_paired >= MIN_PAIRED_FRACTION * n_short:
        return ()
    short = ename if len(est) <= len(ref) else rname
    msg = (f"only {n_paired} of {n_short} poses of {short} are paired "
           f"({100.0 * n_paired / n_short:.0f} %): the metric covers under half of the shorter "
           "trajectory; check the stamps, --t-max-diff and --t-offset")
    log.warning("%s", msg)
    return (msg,)


def associate(ref: Trajectory, est: Trajectory, settings: AssociationSettings | None = None
              ) -> Association:
    """Pair ``ref`` and ``est`` poses (see the module docstring); AssociationError if none match
    or if a stamp-less KITTI trajectory would be paired by time with a stamped one."""
    s = settings or AssociationSettings()
    rname, ename = ref.name or "reference", est.name or "estimate"
    if s.method != "index":
        _check_stamped(ref, est, rname, ename)
    if s.method == "index" or (is_stampless(ref) and is_stampless(est)):
        # two stamp-less (KITTI) files pair by index whatever was asked: their made-up stamps
        # 0..N-1 would pair pose k with pose k at any length, silently
        if len(ref) != len(est):
            raise AssociationError(
                f"{rname} has {len(ref)} poses and {ename} {len(est)}: pairing by index "
                "(files without stamps) needs equal lengths"
            )
        ids = np.arange(len(ref), dtype=np.intp)
        return Association(ref, est, ids, ids)
    est_longer = len(est) > len(ref)
    short, long_ = (ref, est) if est_longer else (est, ref)
    offset = s.t_offset if est_longer else -s.t_offset
    i_short, i_long = matching_time_indices(short.timestamps, long_.timestamps, s.max_diff,
                                            offset)
    if i_short.size == 0:
        def span(t: Trajectory) -> str:
            return (f"{t.timestamps.min():.6f}..{t.timestamps.max():.6f} s" if len(t)
                    else "empty")
        raise AssociationError(
            f"no overlapping timestamps between {rname} ({span(ref)}) and {ename} ({span(est)}) "
            f"with max diff {s.max_diff} s and offset {s.t_offset} s{_magnitude_hint(ref, est)}"
        )
    short_m = take(short, i_short)
    if s.method == "interpolate":
        order = np.argsort(long_.timestamps, kind="stable")  # searchsorted needs sorted stamps
        long_m, i_sorted = interpolate_trajectory(take(long_, order), short_m.timestamps - offset)
        i_long = order[i_sorted]
    else:
        long_m = take(long_, i_long)
    log.debug("associated %d of %d poses", i_short.size, len(short))
    warns = _coverage_warnings(int(i_short.size), ref, est, rname, ename)
    if est_longer:
        return Association(short_m, long_m, i_short, i_long, warns)
    return Association(long_m, short_m, i_long, i_short, warns)
