"""Absolute pose error (APE), equal to evo's ``evo_ape``: associate, align, compare per pose.

Error pose E = T_est⁻¹·T_ref after aligning the estimate; relations: ``trans`` ‖p_est − p_ref‖,
``rot-deg``/``rot-rad`` angle of E's rotation, ``rot-part`` ‖R_E − I‖_F, ``full`` ‖E − I‖_F.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.errors import AssociationError, SettingsError
from vslam.metrics.align import align_trajectory
from vslam.metrics.associate import AssociationSettings, associate
from vslam.metrics.raw import raw_rotations, rotation_matrices
from vslam.metrics.result import MetricResult
from vslam.metrics.stats import error_stats
from vslam.trajectory import Trajectory

__all__ = ["RELATIONS", "Relation", "ape", "ape_errors", "pose_error_values"]

Relation = Literal["trans", "rot-deg", "rot-rad", "rot-part", "full"]
RELATIONS: tuple[str, ...] = ("trans", "rot-deg", "rot-rad", "rot-part", "full")


def pose_error_values(rot: Rotation, trans: NDArray[np.float64], relation: str,
                      rot_matrices: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Scalar errors of error poses E = (rot, trans) for a relation (vectorised).

    ``rot_matrices`` (M,3,3), when given, are E's rotation blocks as computed from raw file
    matrices; ``rot-part``/``full`` then use them verbatim, as evo does.
    """
    if relation == "trans":
        return np.linalg.norm(trans, axis=1)
    if relation in ("rot-rad", "rot-deg"):
        ang = np.linalg.norm(rot.as_rotvec(), axis=1)
        return np.rad2deg(ang) if relation == "rot-deg" else ang
    mats = rot.as_matrix() if rot_matrices is None else rot_matrices
    rdiff = np.linalg.norm(mats - np.eye(3), axis=(1, 2))
    if relation == "rot-part":
        return rdiff
    if relation == "full":
        return np.sqrt(rdiff**2 + np.sum(trans * trans, axis=1))
    raise SettingsError(f"unknown pose relation {relation!r}, expected one of {RELATIONS}")


def ape_errors(ref: Trajectory, est: Trajectory, relation: str = "trans"
               ) -> NDArray[np.float64]:
    """Per-pose APE of already associated and aligned trajectories (equal lengths)."""
    if len(ref) != len(est):
        raise AssociationError(f"APE needs equal lengths, got {len(ref)} and {len(est)}")
    if relation == "trans":
        return np.linalg.norm(est.positions - ref.positions, axis=1)
    if raw_rotations(ref) is not None or raw_rotations(est) is not None:
        # raw KITTI blocks: E = T_est⁻¹T_ref with inverse = Rᵀ, exactly as evo computes it
        me, mr = rotation_matrices(est), rotation_matrices(ref)
        rmat = np.matmul(me.transpose(0, 2, 1), mr)
        trans = np.einsum("nji,nj->ni", me, ref.positions - est.positions)
        return pose_error_values(Rotation.from_matrix(rmat), trans, relation, rmat)
    r_est_inv = est.rotations.inv()
    rot = r_est_inv * ref.rotations
    trans = r_est_inv.apply(ref.positions - est.positions)
    return pose_error_values(rot, trans, relation)


def ape(
    ref: Trajectory,
    est: Trajectory,
    *,
    relation: str = "trans",
    align: str = "none",
    n_to_align: int = -1,
    association: AssociationSettings | None = None,
) -> MetricResult:
    """APE of ``est`` against ``ref``: associate (evo's nearest stamp by default), align, stats."""
    if relation not in RELATIONS:
        raise SettingsError(f"unknown pose relation {relation!r}, expected one of {RELATIONS}")
    pair = associate(ref, est, association)
    # position errors do not depend on the twist about a straight reference; rotation ones do
    est_al, alignment = align_trajectory(pair.est, pair.ref, align, n_to_align,
                                         straight_ok=relation == "trans")
    errors = ape_errors(pair.ref, est_al, relation)
    k = np.arange(len(errors), dtype=np.intp)
    return MetricResult(
        metric="ape", relation=relation, align=align, stats=error_stats(errors), errors=errors,
        alignment=alignment, ref_name=ref.name, est_name=est.name, reference=pair.ref,
        aligned_estimate=est_al, warnings=pair.warnings + alignment.warnings,
        pairs=np.column_stack([k, k]),
    )
