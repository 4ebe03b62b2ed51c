"""Trajectory alignment: Umeyama (1991) SE(3)/Sim(3)/scale-only, origin, and 4-DoF (x, y, z, yaw).

All methods estimate ``p_ref ≈ s·R·p_est + t`` from the first ``n_to_align`` associated
positions (all when −1, as evo) and apply it to the whole estimate. ``posyaw`` restricts R to a
rotation about z (gravity-aligned ground robots / VIO); ``origin`` maps the first estimate pose
onto the first reference pose; ``scale`` applies only the Sim(3) scale, like evo's ``-s``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.errors import AlignmentError
from vslam.metrics.raw import raw_rotations, with_raw
from vslam.trajectory import Trajectory, pq_to_matrices

__all__ = [
    "ALIGN_METHODS",
    "AlignMethod",
    "Alignment",
    "align_trajectory",
    "quat_multiply",
    "umeyama",
    "yaw_fit",
]

log = logging.getLogger(__name__)

AlignMethod = Literal["none", "se3", "sim3", "scale", "origin", "posyaw"]
ALIGN_METHODS: tuple[str, ...] = ("none", "se3", "sim3", "scale", "origin", "posyaw")


@dataclass(frozen=True, eq=False)
class Alignment:
    """A similarity ``p ← s·R·p + t`` applied to the estimate (identity for ``none``)."""

    method: str
    rotation: F64
    translation: F64
    scale: float
    #: What the caller should know about the fit (e.g. a straight line's undetermined roll).
    warnings: tuple[str, ...] = ()

    def apply(self, traj: Trajectory) -> Trajectory:
        """The aligned trajectory (rotations left-multiplied by R, positions mapped).

        Raw KITTI rotation blocks, when present, are left-multiplied by R as well (as evo).
        """
        if not len(traj):
            return traj
        qa = Rotation.from_matrix(self.rotation).as_quat()
        out = Trajectory(traj.timestamps,
                         self.scale * traj.positions @ self.rotation.T + self.translation,
                         quat_multiply(qa, traj.quaternions), traj.name)
        raw = raw_rotations(traj)
        return with_raw(out, None if raw is None else np.matmul(self.rotation, raw))

    def matrix(self) -> F64:
        """4×4 Sim(3) matrix [sR | t]."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m


def quat_multiply(a: F64, b: F64) -> F64:
    """Hamilton product a ⊗ b of xyzw quaternions (broadcasting), i.e. rotation a·b."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


#: Second/first singular value of the cross-covariance below which the positions are taken
#: as collinear (refused) or nearly so (warned): the rotation about the line is not fixed.
COLLINEAR_RATIO = 1e-9
ILL_CONDITIONED_RATIO = 1e-4


def umeyama(x: F64, y: F64, with_scale: bool = False, allow_collinear: bool = False
            ) -> tuple[F64, F64, float]:
    """Least-squares (R, t, s) with ``y ≈ s·R·x + t`` for (N,3) point sets (Umeyama 1991).

    Points on a straight line (rank 1 relative to the largest spread; an absolute eps took
    the rounding noise of a line off the axes for a second direction) leave the rotation about
    the line free: AlignmentError, or with ``allow_collinear`` the smallest rotation taking
    one line onto the other (no twist about it)."""
    r, t, c, _ = _umeyama(x, y, with_scale, allow_collinear)
    return r, t, c


def _umeyama(x: F64, y: F64, with_scale: bool, allow_collinear: bool
             ) -> tuple[F64, F64, float, bool]:
    """:func:`umeyama`, and whether the points were collinear (the twist-free fit taken)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = x.shape[0]
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x = float(np.sum(xc * xc)) / n
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    if d[0] <= np.finfo(d.dtype).eps:
        raise AlignmentError(
            f"degenerate point set for alignment ({n} poses, rank < 2): the trajectory barely "
            "moves"
        )
    if d[1] <= COLLINEAR_RATIO * d[0]:
        if not allow_collinear:
            raise AlignmentError(
                f"degenerate point set for alignment ({n} poses on a straight line): the "
                "rotation about the line is undetermined; align on more of the trajectory"
            )
        # the least-angle rotation taking one line's direction onto the other's
        r = Rotation.align_vectors(u[:, 0][None], vt[0][None])[0].as_matrix()
        c = d[0] / sigma_x if with_scale else 1.0
        return r, my - c * (r @ mx), c, True
    if d[1] < ILL_CONDITIONED_RATIO * d[0]:
        log.info("alignment over %d poses is ill-conditioned (nearly a straight line: "
                 "second/first spread %.1e)", n, d[1] / d[0])
    s_mat = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s_mat[2, 2] = -1.0
    r = u @ s_mat @ vt
    c = float(np.trace(np.diag(d) @ s_mat)) / sigma_x if with_scale else 1.0
    t = my - c * (r @ mx)
    return r, t, c, False


def yaw_fit(x: F64, y: F64) -> tuple[F64, F64]:
    """Least-squares rotation about z and 3-D translation with ``y ≈ Rz·x + t`` (4-DoF)."""
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    num = float(np.sum(xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]))
    den = float(np.sum(xc[:, 0] * yc[:, 0] + xc[:, 1] * yc[:, 1]))
    if abs(num) + abs(den) <= np.finfo(float).eps * max(1.0, float(np.abs(xc).sum())):
        raise AlignmentError("degenerate point set for 4-DoF alignment: no horizontal motion")
    yaw = np.arctan2(num, den)
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r, my - r @ mx


def align_trajectory(est: Trajectory, ref: Trajectory, method: str = "se3",
                     n_to_align: int = -1, straight_ok: bool = False
                     ) -> tuple[Trajectory, Alignment]:
    """Align associated ``est`` onto ``ref`` (equal lengths); returns (aligned est, alignment).

    Raises AlignmentError for an unknown method, too few poses (< 3 for Umeyama, < 2 for
    posyaw/origin: 1) or a degenerate (motionless/collinear) point set. ``straight_ok``: the
    caller's figures do not depend on the rotation about a straight line (position APE, RPE,
    drift), so a line aligned on all poses is fitted with the smallest rotation and a warning.
    """
    if method not in ALIGN_METHODS:
        raise AlignmentError(f"unknown alignment {method!r}, expected one of {ALIGN_METHODS}")
    if len(est) != len(ref):
        raise AlignmentError(f"alignment needs equal lengths, got {len(est)} and {len(ref)}")
    if n_to_align not in (-1, None) and n_to_align < 1:
        raise AlignmentError(f"--n-to-align must be -1 (all) or >= 1, got {n_to_align}")
    eye, zero = np.eye(3), np.zeros(3)
    if method == "none":
        return est, Alignment("none", eye, zero, 1.0)
    n = len(est) if n_to_align in (-1, None) or n_to_align > len(est) else int(n_to_align)
    if method == "origin":
        if len(est) < 1:
            raise AlignmentError("too few poses to align: 0")
        t_ref0 = pq_to_matrices(ref.positions[:1], ref.quaternions[:1])[0]
        t_est0 = pq_to_matrices(est.positions[:1], est.quaternions[:1])[0]
        m = t_ref0 @ np.linalg.inv(t_est0)
        al = Alignment("origin", m[:3, :3], m[:3, 3].copy(), 1.0)
        return al.apply(est), al
    need = 2 if method == "posyaw" else 3
    if n < need:
        raise AlignmentError(
            f"too few poses to align with {method}: {n} (need at least {need})"
            + (f"; {est.name or 'estimate'} vs {ref.name or 'reference'}" if est.name else "")
        )
    x, y = est.positions[:n], ref.positions[:n]
    if method == "posyaw":
        r, t = yaw_fit(x, y)
        al = Alignment("posyaw", r, t, 1.0)
        return al.apply(est), al
    # a straight line aligned on all poses: any twist about it gives the same position errors
    # (a line has no off-line part to turn), so take the smallest rotation and say so; on part
    # of the poses the twist would move the rest by an arbitrary amount, so that is refused
    free_twist = straight_ok and n == len(est)
    r, t, s, collinear = _umeyama(x, y, method in ("sim3", "scale"), free_twist)
    notes: tuple[str, ...] = ()
    if collinear:
        notes = (f"{ref.name or 'reference'} runs on a straight line: the alignment's rotation "
                 "about it is undetermined (smallest rotation taken); the figures here do not "
                 "depend on it",)
        log.warning("%s", notes[0])
    if method == "scale":
        al = Alignment("scale", eye, zero, s, notes)
    else:
        al = Alignment(method, r, t, s, notes)
    return al.apply(est), al

