"""Motion-only bundle adjustment: the camera pose from fixed 3-D points, ORB-SLAM style.

Stereo observations contribute a (u_l, v, u_r) reprojection error, monocular ones (u, v);
each is weighted by its octave's inverse variance and robustified with a Huber kernel at
sqrt(χ²₀.₉₅) (7.815 for 3 dof, 5.991 for 2). Four rounds of Levenberg–Marquardt are run; after
each, every observation is re-classified as inlier/outlier by its χ², outliers leave the next
round, and the kernel is dropped after the second round, as ORB-SLAM's PoseOptimization does.
The Levenberg–Marquardt loop is one compiled numba kernel (:mod:`.track_kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.slam.constants import CHI2_MONO_95, CHI2_STEREO_95
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.geometry import orthonormalize

__all__ = [
    "CHI2_MONO",
    "CHI2_STEREO",
    "PoseResult",
    "optimize_frame_pose",
    "optimize_pose",
    "reprojection_chi2",
]

#: The inlier gates (χ² 0.95, 3 and 2 dof), kept under their old names for importers.
CHI2_STEREO = CHI2_STEREO_95
CHI2_MONO = CHI2_MONO_95


@dataclass(frozen=True, slots=True)
class PoseResult:
    """Optimised ``T_cw``, per-observation inlier mask and count."""

    T_cw: F64 = field(repr=False)
    inliers: NDArray[np.bool_] = field(repr=False)
    n_inliers: int


def _kernels() -> Any:
    """The compiled kernels (numba is imported on first use, not with this module)."""
    from vslam.slam.frontend import track_kernels

    return track_kernels


def _cam_row(cam: StereoCamera) -> F64:
    """(fx, fy, cx, cy, bf): the intrinsics the kernels read."""
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.bf], dtype=np.float64)


def _residuals(
    T_cw: F64, pw: F64, obs: F64, is_stereo: NDArray[np.bool_], cam: StereoCamera
) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Residuals obs − proj (M,3) (third entry 0 for mono), camera points (M,3), z > 0 mask."""
    m = pw.shape[0]
    e, pc, front = np.empty((m, 3)), np.empty((m, 3)), np.empty(m, dtype=bool)
    _kernels().pose_residuals(
        np.ascontiguousarray(T_cw, dtype=np.float64), pw, obs, is_stereo, _cam_row(cam), e, pc,
        front,
    )
    return e, pc, front


def reprojection_chi2(
    T_cw: F64,
    pw: F64,
    obs: F64,
    inv_sigma2: F64,
    cam: StereoCamera,
    res: tuple[F64, F64, NDArray[np.bool_]] | None = None,
) -> tuple[F64, NDArray[np.bool_]]:
    """χ² per observation (inverse-variance weighted squared error) and the stereo mask.

    ``obs`` is (M,3) ``(u_l, v, u_r)`` with ``u_r < 0`` for monocular observations; points
    behind the camera get χ² = inf. ``res``: :func:`_residuals` at ``T_cw`` if already known.
    """
    is_stereo = obs[:, 2] >= 0
    e, _, front = res if res is not None else _residuals(T_cw, pw, obs, is_stereo, cam)
    chi2 = inv_sigma2 * np.einsum("ij,ij->i", e, e)
    return np.where(front, chi2, np.inf), is_stereo


def _normal_equations(
    T_cw: F64,
    pw: F64,
    obs: F64,
    is_stereo: NDArray[np.bool_],
    info: F64,
    active: NDArray[np.bool_],
    delta: F64 | None,
    cam: StereoCamera,
) -> tuple[F64, F64, float]:
    """H (6,6), b (6,) and robust cost of the active observations at ``T_cw`` (the compiled
    kernels :func:`optimize_pose` iterates with, exposed for the derivative checks)."""
    e, pc, front = _residuals(T_cw, pw, obs, is_stereo, cam)
    d = np.zeros(pw.shape[0]) if delta is None else np.asarray(delta, dtype=np.float64)
    k = _kernels()
    H, b = k.pose_normal_equations(
        e, pc, front, is_stereo, info, active, d, delta is not None, _cam_row(cam)
    )
    return H, b, float(k.pose_cost(e, front, info, active, d, delta is not None))


def _robust_cost(
    T_cw: F64,
    pw: F64,
    obs: F64,
    is_stereo: NDArray[np.bool_],
    info: F64,
    active: NDArray[np.bool_],
    delta: F64 | None,
    cam: StereoCamera,
) -> float:
    """Robust (Huber at ``delta``; plain when None) cost at ``T_cw``, +1e6 per active point
    behind the camera."""
    e, _, front = _residuals(T_cw, pw, obs, is_stereo, cam)
    d = np.zeros(pw.shape[0]) if delta is None else np.asarray(delta, dtype=np.float64)
    return float(_kernels().pose_cost(e, front, info, active, d, delta is not None))


def optimize_pose(
    T_cw: F64,
    points_w: F64,
    obs: F64,
    inv_sigma2: F64,
    camera: StereoCamera,
    *,
    rounds: int = 4,
    iterations: int = 10,
    chi2_stereo: float = CHI2_STEREO,
    chi2_mono: float = CHI2_MONO,
) -> PoseResult:
    """Optimise ``T_cw`` against fixed ``points_w`` (M,3) observed at ``obs`` (M,3).

    ``obs`` rows are ``(u_l, v, u_r)`` with ``u_r < 0`` meaning monocular. Returns the pose
    and the inlier mask after the last re-classification. The loop runs compiled (one numba
    call, GIL released): in numpy its ~400 small array operations per call cost more than the
    arithmetic.
    """
    T = np.array(T_cw, dtype=np.float64)
    pw = np.ascontiguousarray(points_w, dtype=np.float64)
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    info = np.ascontiguousarray(inv_sigma2, dtype=np.float64)
    m = pw.shape[0]
    if m < 3:
        return PoseResult(T, np.zeros(m, bool), 0)
    is_stereo = obs[:, 2] >= 0
    thr = np.where(is_stereo, chi2_stereo, chi2_mono)
    T, inlier = _kernels().pose_levenberg_marquardt(
        T, pw, obs, info, is_stereo, thr, _cam_row(camera), rounds, iterations
    )
    return PoseResult(orthonormalize(T), inlier, int(inlier.sum()))


def optimize_frame_pose(
    frame: Frame, T_init: F64, camera: StereoCamera, pyramid: Pyramid, mono_beyond: float | None
) -> tuple[int, int | None]:
    """Optimise ``frame.T_cw`` from its matches and flag its outliers; (#map-point inliers,
    #inliers incl. visual-odometry points; None: under 3 matches, not optimised). Stereo
    matches deeper than ``mono_beyond`` enter as monocular ones (little depth information)."""
    m = np.flatnonzero(frame.matched())
    if m.size < 3:
        return 0, None
    ur = frame.u_right[m]
    if mono_beyond is not None:
        ur = np.where(frame.depth[m] > mono_beyond, -1.0, ur)
    obs = np.column_stack([frame.xy[m], ur])
    info = pyramid.inv_level_sigma2[frame.octave[m]]
    res = optimize_pose(T_init, frame.point_xyz[m], obs, info, camera)
    frame.T_cw = res.T_cw
    frame.outlier[:] = False
    frame.outlier[m] = ~res.inliers
    return int((res.inliers & (frame.point_ids[m] >= 0)).sum()), int(res.inliers.sum())
