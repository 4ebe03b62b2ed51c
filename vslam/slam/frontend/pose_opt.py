"""Motion-only bundle adjustment: the camera pose from fixed 3-D points, ORB-SLAM style.

Stereo observations contribute a (u_l, v, u_r) reprojection error, monocular ones (u, v);
each is weighted by its octave's inverse variance and robustified with a Huber kernel at
sqrt(χ²₀.₉₅) (7.815 for 3 dof, 5.991 for 2). Four rounds of Levenberg–Marquardt are run; after
each, every observation is re-classified as inlier/outlier by its χ², outliers leave the next
round, and the kernel is dropped after the second round, as ORB-SLAM's PoseOptimization does.
Vectorised Gauss–Newton in numpy: ~1000 points cost well under a millisecond per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam.constants import CHI2_MONO_95, CHI2_STEREO_95
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.geometry import orthonormalize, se3_exp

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

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PoseResult:
    """Optimised ``T_cw``, per-observation inlier mask and count."""

    T_cw: F64 = field(repr=False)
    inliers: NDArray[np.bool_] = field(repr=False)
    n_inliers: int


def _residuals(
    T_cw: F64, pw: F64, obs: F64, is_stereo: NDArray[np.bool_], cam: StereoCamera
) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Residuals obs − proj (M,3) (third entry 0 for mono), camera points (M,3), z > 0 mask."""
    pc = pw @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    front = z > 1e-6
    inv_z = 1.0 / np.where(front, z, 1.0)
    u = cam.fx * pc[:, 0] * inv_z + cam.cx
    v = cam.fy * pc[:, 1] * inv_z + cam.cy
    ur = u - cam.bf * inv_z
    e = np.empty((pw.shape[0], 3))
    e[:, 0] = obs[:, 0] - u
    e[:, 1] = obs[:, 1] - v
    e[:, 2] = np.where(is_stereo, obs[:, 2] - ur, 0.0)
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
    res: tuple[F64, F64, NDArray[np.bool_]] | None = None,
) -> tuple[F64, F64, float]:
    """H (6,6), b (6,) and robust cost of the active observations at ``T_cw``; ``res`` is
    :func:`_residuals` at ``T_cw`` when the caller already has it."""
    e, pc, front = res if res is not None else _residuals(T_cw, pw, obs, is_stereo, cam)
    act = active & front
    e, pc, w_info = e[act], pc[act], info[act]
    st = is_stereo[act]
    chi2 = w_info * np.einsum("ij,ij->i", e, e)
    if delta is not None:
        d = delta[act]
        r = np.sqrt(chi2)
        w = np.where(r <= d, 1.0, d / np.maximum(r, 1e-12))
        cost = float(np.where(r <= d, chi2, 2.0 * d * r - d * d).sum())
    else:
        w = np.ones_like(chi2)
        cost = float(chi2.sum())
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    iz = 1.0 / z
    xz, yz = x * iz, y * iz
    m = pc.shape[0]
    # J = d(u, v, ur)/d(pc) · [I, -[pc]x] (left perturbation (rho, phi)), written out: (m,3,6)
    J = np.empty((m, 3, 6))
    fxz, fyz = cam.fx * iz, cam.fy * iz
    J[:, 0, 0] = fxz
    J[:, 0, 1] = 0.0
    J[:, 0, 2] = -fxz * xz
    J[:, 0, 3] = -cam.fx * xz * yz
    J[:, 0, 4] = cam.fx * (1.0 + xz * xz)
    J[:, 0, 5] = -cam.fx * yz
    J[:, 1, 0] = 0.0
    J[:, 1, 1] = fyz
    J[:, 1, 2] = -fyz * yz
    J[:, 1, 3] = -cam.fy * (1.0 + yz * yz)
    J[:, 1, 4] = cam.fy * xz * yz
    J[:, 1, 5] = cam.fy * xz
    bz2 = cam.bf * iz * iz  # the right image's extra term on u: d(-bf/z)
    J[:, 2, :] = J[:, 0, :]
    J[:, 2, 2] += bz2
    J[:, 2, 3] += bz2 * y
    J[:, 2, 4] -= bz2 * x
    J[~st, 2, :] = 0.0
    # H = Σ w Jᵀ J and b = Σ w Jᵀ e as one (3m,6) product each (BLAS, no 3-operand einsum)
    sw = np.sqrt(w * w_info)
    A = (J * sw[:, None, None]).reshape(-1, 6)
    H = A.T @ A
    b = A.T @ (e * sw[:, None]).reshape(-1)
    return H, b, cost


def _robust_cost(
    T_cw: F64,
    pw: F64,
    obs: F64,
    is_stereo: NDArray[np.bool_],
    info: F64,
    active: NDArray[np.bool_],
    delta: F64 | None,
    cam: StereoCamera,
    res: tuple[F64, F64, NDArray[np.bool_]] | None = None,
) -> float:
    """Robust cost at ``T_cw`` (+1e6 per active point behind the camera); ``res`` as in
    :func:`_normal_equations`."""
    e, _, front = res if res is not None else _residuals(T_cw, pw, obs, is_stereo, cam)
    act = active & front
    chi2 = info[act] * np.einsum("ij,ij->i", e[act], e[act])
    if delta is None:
        return float(chi2.sum()) + 1e6 * float((active & ~front).sum())
    d = delta[act]
    r = np.sqrt(chi2)
    return float(np.where(r <= d, chi2, 2.0 * d * r - d * d).sum()) + 1e6 * float(
        (active & ~front).sum()
    )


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
    and the inlier mask after the last re-classification.
    """
    T = np.array(T_cw, dtype=np.float64)
    pw = np.asarray(points_w, dtype=np.float64)
    obs = np.asarray(obs, dtype=np.float64)
    info = np.asarray(inv_sigma2, dtype=np.float64)
    m = pw.shape[0]
    is_stereo = obs[:, 2] >= 0
    thr = np.where(is_stereo, chi2_stereo, chi2_mono)
    delta_all = np.sqrt(thr)
    inlier = np.ones(m, dtype=bool)
    if m < 3:
        return PoseResult(T, np.zeros(m, bool), 0)
    res = _residuals(T, pw, obs, is_stereo, camera)  # always the residuals at T
    for rnd in range(rounds):
        delta = delta_all if rnd < 2 else None
        lam = 1e-4
        cost = _robust_cost(T, pw, obs, is_stereo, info, inlier, delta, camera, res)
        for _ in range(iterations):
            # res at T comes from the accepted step's cost: residuals computed once per pose
            H, b, _ = _normal_equations(T, pw, obs, is_stereo, info, inlier, delta, camera, res)
            improved = False
            for _try in range(6):
                Hd = H + lam * np.diag(np.diag(H) + 1e-9)
                try:
                    step = np.linalg.solve(Hd, b)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                T_new = orthonormalize(se3_exp(step) @ T)
                new_res = _residuals(T_new, pw, obs, is_stereo, camera)
                new_cost = _robust_cost(
                    T_new, pw, obs, is_stereo, info, inlier, delta, camera, new_res
                )
                if new_cost <= cost:
                    T, cost, res = T_new, new_cost, new_res
                    lam = max(lam * 0.1, 1e-7)
                    improved = True
                    break
                lam *= 10.0
            if not improved or float(np.abs(step).max()) < 1e-7:
                break
        chi2, _ = reprojection_chi2(T, pw, obs, info, camera, res)
        inlier = chi2 <= thr
        if inlier.sum() < 10:
            break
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
