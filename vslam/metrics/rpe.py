"""Relative pose error (RPE), equal to evo's ``evo_rpe``, with vectorised pair search.

Error of a pair (i, j): E = (Q_i⁻¹Q_j)⁻¹(P_i⁻¹P_j), Q = reference, P = aligned estimate.
Pairs (found on the estimate's poses unless ``pairs_from_reference``), as evo:

* ``frames``: consecutive (0, δ), (δ, 2δ), …; all pairs (i, i+δ).
* ``m``: consecutive — the path length is accumulated from the last chosen pose, a pose is
  chosen when it reaches δ and the sum restarts at 0 (starting at index 0); all pairs — for each
  i the j > i whose path distance is nearest δ, kept when within ``rel_delta_tol``·δ.
* ``deg``/``rad``: the same with the accumulated rotation angle of consecutive poses;
  all pairs — every (i, j) whose direct angle is within δ ± tol.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.errors import AssociationError, SettingsError
from vslam.metrics.align import align_trajectory
from vslam.metrics.ape import RELATIONS, pose_error_values
from vslam.metrics.associate import AssociationSettings, associate
from vslam.metrics.raw import raw_rotations, relative_translations, rotation_matrices
from vslam.metrics.result import MetricResult
from vslam.metrics.stats import error_stats
from vslam.trajectory import Trajectory

__all__ = [
    "DELTA_UNITS",
    "pairs_by_accumulation",
    "pairs_by_angle",
    "pairs_by_index",
    "pairs_by_path",
    "rpe",
    "rpe_errors",
]

DELTA_UNITS = ("frames", "m", "deg", "rad")
IntPairs = NDArray[np.intp]
_CHUNK = 512


def _as_pairs(i: NDArray[np.integer], j: NDArray[np.integer]) -> IntPairs:
    return np.column_stack([np.asarray(i, np.intp), np.asarray(j, np.intp)]).reshape(-1, 2)


def pairs_by_index(n: int, delta: int, all_pairs: bool = False) -> IntPairs:
    """Index pairs δ frames apart: consecutive (0, δ), (δ, 2δ)… or all (i, i+δ)."""
    if all_pairs:
        i = np.arange(max(n - delta, 0))
        return _as_pairs(i, i + delta)
    ids = np.arange(0, n, delta)
    return _as_pairs(ids[:-1], ids[1:])


def pairs_by_accumulation(steps: F64, delta: float) -> IntPairs:
    """Consecutive pairs where the quantity accumulated over ``steps`` (N−1 increments, from
    the last chosen pose, restarting at 0) first reaches ``delta``; starts at pose 0.

    The running sum is a sequential ``cumsum`` from each chosen pose, so the float rounding is
    the same as evo's ``+=`` loop; the loop runs once per chosen pair, not once per pose.
    """
    n = steps.size + 1
    total = np.concatenate([[0.0], np.cumsum(steps)])
    ids = [0]
    k = 0
    while k < n - 1:
        guess = int(np.searchsorted(total, total[k] + delta, side="left"))
        hi = min(n - 1, max(guess + 2, k + 1))
        while True:
            local = np.cumsum(steps[k:hi])
            m = int(np.searchsorted(local, delta, side="left"))
            if m < local.size or hi >= n - 1:
                break
            hi = min(n - 1, hi + max(hi - k, 16))
        if m >= local.size:
            break
        k = k + m + 1
        ids.append(k)
    arr = np.asarray(ids, dtype=np.intp)
    return _as_pairs(arr[:-1], arr[1:])


def pairs_by_path(positions: F64, delta: float, tol: float, all_pairs: bool = False) -> IntPairs:
    """Pairs by travelled path length (m) between the poses (see the module docstring)."""
    steps = np.linalg.norm(positions[:-1] - positions[1:], axis=1)
    if not all_pairs:
        return pairs_by_accumulation(steps, delta)
    d = np.concatenate([[0.0], np.cumsum(steps)])
    n = d.size
    if n < 2:
        return np.zeros((0, 2), np.intp)
    i = np.arange(n - 1)
    di = d[i]

    def f(j: NDArray[np.intp]) -> F64:
        return (d[j] - di) - delta

    # c = first j > i with f(j) >= 0 (n if none); fix float disagreement of the searchsorted.
    c = np.clip(np.searchsorted(d, di + delta, side="left"), i + 1, n)
    for _ in range(2):
        dec = (c - 1 > i) & (f(np.maximum(c - 1, 0)) >= 0)
        c = np.where(dec, c - 1, c)
        inc = (c < n) & (f(np.minimum(c, n - 1)) < 0)
        c = np.where(inc, c + 1, c)
    has_lo = c - 1 > i
    lo = np.where(has_lo, c - 1, i + 1)
    has_hi = c < n
    hi = np.minimum(c, n - 1)
    a_lo = np.where(has_lo, np.abs(f(lo)), np.inf)
    a_hi = np.where(has_hi, np.abs(f(hi)), np.inf)
    # argmin takes the first index among equal |f|: the start of lo's run of equal distances.
    lo_start = np.maximum(np.searchsorted(d, d[lo], side="left"), i + 1)
    take_lo = a_lo <= a_hi
    best = np.where(take_lo, lo_start, hi)
    err = np.where(take_lo, a_lo, a_hi)
    ok = err <= tol
    return _as_pairs(i[ok], best[ok])


def pairs_by_angle(rotations: Rotation, delta: float, tol: float, all_pairs: bool = False
                   ) -> IntPairs:
    """Pairs by rotation angle (rad): accumulated between consecutive poses, or direct angle
    of every (i, j) within [δ − tol, δ + tol] for all pairs (chunked O(N²), vectorised)."""
    n = len(rotations)
    if n < 2:
        return np.zeros((0, 2), np.intp)
    if not all_pairs:
        steps = (rotations[:-1].inv() * rotations[1:]).magnitude()
        return pairs_by_accumulation(steps, delta)
    q = rotations.as_quat()
    out_i: list[NDArray[np.intp]] = []
    out_j: list[NDArray[np.intp]] = []
    lo_b, hi_b = delta - tol, delta + tol
    for a in range(0, n - 1, _CHUNK):
        rows = np.arange(a, min(a + _CHUNK, n - 1))
        # |<q_i, q_j>| = cos(angle/2) → angle = 2·arccos(|dot|); rotvec norm for exactness near 0.
        dots = np.abs(q[rows] @ q.T)
        ang = 2.0 * np.arccos(np.clip(dots, -1.0, 1.0))
        mask = (ang >= lo_b - 1e-6) & (ang <= hi_b + 1e-6)
        mask &= np.arange(n)[None, :] > rows[:, None]
        ii, jj = np.nonzero(mask)
        if ii.size:
            # exact angles for candidates (the arccos form is only a coarse filter)
            exact = (rotations[rows[ii]].inv() * rotations[jj]).magnitude()
            keep = (exact >= lo_b) & (exact <= hi_b)
            out_i.append(rows[ii][keep])
            out_j.append(jj[keep])
    if not out_i:
        return np.zeros((0, 2), np.intp)
    return _as_pairs(np.concatenate(out_i), np.concatenate(out_j))


def rpe_errors(ref: Trajectory, est: Trajectory, pairs: IntPairs, relation: str = "trans"
               ) -> F64:
    """Per-pair RPE values of associated (and aligned) trajectories for index pairs (M, 2)."""
    if len(ref) != len(est):
        raise AssociationError(f"RPE needs equal lengths, got {len(ref)} and {len(est)}")
    i, j = pairs[:, 0], pairs[:, 1]
    dt_q = relative_translations(ref, i, j)
    dt_p = relative_translations(est, i, j)
    raw = raw_rotations(ref) is not None or raw_rotations(est) is not None
    if relation == "trans":
        # ‖R_qᵀ(t_p − t_q)‖: a rotation keeps the norm (the raw blocks, nearly so, as evo)
        v = dt_p - dt_q
        if raw:
            mq = rotation_matrices(ref)
            v = np.einsum("mji,mj->mi", mq[j], np.einsum("mij,mj->mi", mq[i], v))
        return np.linalg.norm(v, axis=1)
    if not raw:
        _, dr_q = ref.relative(i, j)
        _, dr_p = est.relative(i, j)
        inv_q = dr_q.inv()
        rot = inv_q * dr_p
        trans = inv_q.apply(dt_p - dt_q) if len(i) else np.zeros((0, 3))
    else:  # raw KITTI blocks: evo's matrix products, so the numbers agree to rounding
        mq, mp = rotation_matrices(ref), rotation_matrices(est)
        rq = np.matmul(mq[i].transpose(0, 2, 1), mq[j])
        rp = np.matmul(mp[i].transpose(0, 2, 1), mp[j])
        rmat = np.matmul(rq.transpose(0, 2, 1), rp)
        trans = np.einsum("mji,mj->mi", rq, dt_p - dt_q)
        return pose_error_values(Rotation.from_matrix(rmat), trans, relation, rmat)
    return pose_error_values(rot, trans, relation)

def rpe(
    ref: Trajectory,
    est: Trajectory,
    *,
    relation: str = "trans",
    delta: float = 1.0,
    unit: str = "frames",
    all_pairs: bool = False,
    align: str = "none",
    n_to_align: int = -1,
    association: AssociationSettings | None = None,
    rel_delta_tol: float = 0.1,
    pairs_from_reference: bool = False,
) -> MetricResult:
    """RPE of ``est`` against ``ref``: associate, align, choose pairs, stats (evo's definition)."""
    if relation not in RELATIONS:
        raise SettingsError(f"unknown pose relation {relation!r}, expected one of {RELATIONS}")
    if unit not in DELTA_UNITS:
        raise SettingsError(f"unknown delta unit {unit!r}, expected one of {DELTA_UNITS}")
    if not np.isfinite(rel_delta_tol) or rel_delta_tol < 0:
        raise SettingsError(f"--delta-tol must be a finite number >= 0, got {rel_delta_tol}")
    if not np.isfinite(delta) or delta <= 0 or (unit == "frames" and float(delta) != int(delta)):
        extra = " and an integer for frames" if unit == "frames" else ""
        raise SettingsError(f"--delta must be a positive number{extra}, got {delta}")
    if (unit == "deg" and delta > 180) or (unit == "rad" and delta > np.pi):
        raise SettingsError(f"--delta {delta} {unit} is beyond a half turn")
    pair = associate(ref, est, association)
    # relative errors do not depend on the alignment's rotation (a straight line is fine)
    est_al, alignment = align_trajectory(pair.est, pair.ref, align, n_to_align,
                                         straight_ok=True)
    base = pair.ref if pairs_from_reference else est_al
    n = len(base)
    if unit == "frames":
        pairs = pairs_by_index(n, int(delta), all_pairs)
    elif unit == "m":
        pairs = pairs_by_path(base.positions, float(delta), float(delta) * rel_delta_tol,
                              all_pairs)
    else:
        d = float(np.deg2rad(delta)) if unit == "deg" else float(delta)
        pairs = pairs_by_angle(base.rotations, d, d * rel_delta_tol, all_pairs)
    if pairs.shape[0] == 0:
        raise AssociationError(
            f"RPE: delta = {delta} {unit} gives no pose pairs among {n} associated poses of "
            f"{est.name or 'the estimate'}; use a smaller delta"
        )
    errors = rpe_errors(pair.ref, est_al, pairs, relation)
    return MetricResult(
        metric="rpe", relation=relation, align=align, stats=error_stats(errors), errors=errors,
        alignment=alignment, ref_name=ref.name, est_name=est.name, reference=pair.ref,
        aligned_estimate=est_al, warnings=pair.warnings + alignment.warnings, pairs=pairs,
        delta=float(delta), unit=unit, all_pairs=all_pairs,
    )
