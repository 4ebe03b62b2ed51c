"""Motion-only BA's normal equations against finite differences of its own cost."""

from __future__ import annotations

import numpy as np

from vslam.camera import StereoCamera
from vslam.slam.frontend.pose_opt import _normal_equations, _robust_cost, optimize_pose
from vslam.slam.geometry import se3_exp

CAM = StereoCamera(fx=718.0, fy=716.0, cx=607.0, cy=185.0, baseline=0.54, width=1226, height=370)


def _scene(seed: int, m: int = 300) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    pw = np.c_[rng.uniform(-10, 10, m), rng.uniform(-3, 3, m), rng.uniform(3, 40, m)]
    u = CAM.fx * pw[:, 0] / pw[:, 2] + CAM.cx
    v = CAM.fy * pw[:, 1] / pw[:, 2] + CAM.cy
    obs = np.c_[u, v, u - CAM.bf / pw[:, 2]] + rng.normal(0, 1.0, (m, 3))
    obs[rng.random(m) < 0.3, 2] = -1.0  # monocular observations
    info = rng.choice([1.0, 1 / 1.44, 1 / 2.07], m)
    return pw, obs, info


def test_normal_equations_match_finite_differences_of_the_cost() -> None:
    """b = −½ ∇ξ cost(exp(ξ)·T) and H = Σ w JᵀJ with J by central differences (no kernel)."""
    pw, obs, info = _scene(0)
    st = obs[:, 2] >= 0
    act = np.ones(len(pw), bool)
    T = se3_exp(np.array([0.05, -0.02, 0.1, 0.01, -0.02, 0.015]))
    H, b, cost = _normal_equations(T, pw, obs, st, info, act, None, CAM)
    assert cost == _robust_cost(T, pw, obs, st, info, act, None, CAM)
    h = 1e-6
    grad = np.zeros(6)
    J_fd = np.zeros((len(pw), 3, 6))

    def proj(Tc: np.ndarray) -> np.ndarray:
        pc = pw @ Tc[:3, :3].T + Tc[:3, 3]
        u = CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx
        v = CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy
        return np.c_[u, v, np.where(st, u - CAM.bf / pc[:, 2], 0.0)]

    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        Tp, Tm = se3_exp(d) @ T, se3_exp(-d) @ T
        grad[k] = (
            _robust_cost(Tp, pw, obs, st, info, act, None, CAM)
            - _robust_cost(Tm, pw, obs, st, info, act, None, CAM)
        ) / (2 * h)
        J_fd[:, :, k] = (proj(Tp) - proj(Tm)) / (2 * h)
    np.testing.assert_allclose(b, -0.5 * grad, rtol=1e-4, atol=1e-3)
    H_fd = np.einsum("m,mik,mil->kl", info, J_fd, J_fd)
    np.testing.assert_allclose(H, H_fd, rtol=1e-5, atol=1e-3)


def test_optimize_pose_recovers_the_true_pose_with_outliers() -> None:
    """Noise-free observations of the true pose plus 10 % gross outliers: converges to truth."""
    rng = np.random.default_rng(1)
    pw, _, info = _scene(1, m=400)
    T_true = se3_exp(np.array([0.2, -0.1, 0.5, 0.02, -0.03, 0.01]))
    pc = pw @ T_true[:3, :3].T + T_true[:3, 3]
    u = CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx
    v = CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy
    obs = np.c_[u, v, u - CAM.bf / pc[:, 2]]
    bad = rng.random(len(pw)) < 0.1
    obs[bad, :2] += rng.uniform(20, 40, (bad.sum(), 2))
    res = optimize_pose(np.eye(4), pw, obs, info, CAM)
    np.testing.assert_allclose(res.T_cw, T_true, atol=1e-6)
    assert not res.inliers[bad].any() and res.inliers[~bad].all()
