"""SE(3)/SO(3) helpers for the SLAM core: exp/log maps, skew matrices, batched transforms.

Poses are (4,4) float64 homogeneous matrices; ``T_cw`` maps world points into the camera.
Tangent vectors are ``(rho, phi)`` (translation first), perturbations are applied on the left.
"""

from __future__ import annotations

import numpy as np

from vslam.arrays import F64

__all__ = [
    "F64",
    "invert",
    "orthonormalize",
    "se3_exp",
    "se3_log",
    "skew",
    "so3_exp",
    "so3_log",
    "transform",
]


def skew(v: F64) -> F64:
    """(3,) or (N,3) vectors to (3,3) or (N,3,3) skew-symmetric cross-product matrices."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def so3_exp(phi: F64) -> F64:
    """Rotation vector (3,) to rotation matrix (Rodrigues), exact near zero."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(R: F64) -> F64:
    """Rotation matrix to rotation vector (3,), accurate to rounding at every angle.

    θ = atan2(‖w‖/2, (tr R − 1)/2) (``arccos`` of the trace alone loses half the digits near
    0 and π); the axis is w/‖w‖ up to π/2 and, beyond, the largest column of the symmetric
    part (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·a·aᵀ, signed by w, as w vanishes at π."""
    R = np.asarray(R, dtype=np.float64)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s2 = float(np.linalg.norm(w))  # 2 sin θ
    c = (float(np.trace(R)) - 1.0) * 0.5
    theta = float(np.arctan2(0.5 * s2, c))
    if theta < 1e-8:
        return 0.5 * w
    if c >= 0.0:
        return w * (theta / s2)
    b = 0.5 * (R + R.T) - c * np.eye(3)
    i = int(np.argmax(np.diag(b)))
    axis = b[:, i] / np.linalg.norm(b[:, i])
    if np.dot(axis, w) < 0:
        axis = -axis
    return axis * theta


def _left_jacobian(phi: F64) -> F64:
    """SO(3) left Jacobian V used by the SE(3) exponential."""
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * k + (k @ k) / 6.0
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


def se3_exp(xi: F64) -> F64:
    """Tangent vector ``(rho, phi)`` (6,) to a (4,4) pose."""
    xi = np.asarray(xi, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[3:])
    T[:3, 3] = _left_jacobian(xi[3:]) @ xi[:3]
    return T


def se3_log(T: F64) -> F64:
    """(4,4) pose to tangent vector ``(rho, phi)`` (6,)."""
    T = np.asarray(T, dtype=np.float64)
    phi = so3_log(T[:3, :3])
    rho = np.linalg.solve(_left_jacobian(phi), T[:3, 3])
    return np.concatenate([rho, phi])


def invert(T: F64) -> F64:
    """Inverse of a (4,4) rigid transform (or a (N,4,4) stack) without a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform(T: F64, points: F64) -> F64:
    """Apply one (4,4) transform to (N,3) points."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def orthonormalize(T: F64) -> F64:
    """Project the rotation block of a (4,4) pose (or (N,4,4) stack) back onto SO(3).

    Products of poses accumulate rounding; ``invert`` assumes a rigid transform, so without
    this the error of T·T⁻¹ chains grows geometrically over frames.
    """
    T = np.array(T, dtype=np.float64)
    u, _, vt = np.linalg.svd(T[..., :3, :3])
    R = u @ vt
    det = np.linalg.det(R)
    if np.any(det < 0):
        u[..., :, 2] *= np.where(det < 0, -1.0, 1.0)[..., None]
        R = u @ vt
    T[..., :3, :3] = R
    T[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return T
