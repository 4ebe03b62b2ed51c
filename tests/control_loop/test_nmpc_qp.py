"""control_loop.nmpc_qp: the RTI's condensed Gauss–Newton QP against the OCP written out in
numpy (``ocp_cost`` with RK4 rollouts): its gradient is the cost's finite-difference
gradient, its Hessian is JᵀJ of the numerically differentiated residuals, its bounds are
the box and rate limits, and its primal step is the rollout to first order."""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.nmpc_ocp import NU, NmpcParams, ocp_cost
from control_loop.nmpc_qp import build_rti_functions

P = NmpcParams()
N = P.n_steps
X_MSR = np.array([1.0, 2.0, 0.3])


def _controls(du: np.ndarray, ubar: np.ndarray) -> np.ndarray:
    """θ̇_0 fixed (the measured speeds); θ̇_k = θ̄_k + Δθ̇_k for k ≥ 1."""
    u = ubar.copy()
    u[1:] += du.reshape(N - 1, NU)
    return u


def _rollout(u: np.ndarray) -> np.ndarray:
    x = [X_MSR]
    for k in range(N):
        x.append(P.kinematics.rk4(x[-1], u[k], P.dt_ocp))
    return np.array(x)


def _residuals(u: np.ndarray, xr: np.ndarray, xdr: np.ndarray) -> np.ndarray:
    """r with ocp_cost = ½‖r‖² (stages 1…N−1 and the terminal state)."""
    x = _rollout(u)
    ex, ed = x - xr, P.kinematics.se2_rate(x[:N], u) - xdr[:N]
    parts = [np.sqrt(P.q_x) * ex[1:N], np.sqrt(P.q_xdot) * ed[1:N], np.sqrt(P.r) * u[1:N]]
    return np.concatenate([p.ravel() for p in parts] + [np.sqrt(2.0 * np.asarray(P.q_xn)) * ex[N]])


@pytest.fixture(scope="module")
def problem() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(4)
    ubar = np.clip(np.array([0.5, 0.4]) + rng.normal(0, 0.01, (N, NU)), 0.05, 0.75)
    xbar = _rollout(ubar)  # a consistent warm start: no defects
    xr = xbar + rng.normal(0, 0.2, xbar.shape)
    xdr = P.kinematics.se2_rate(xr, ubar[np.minimum(np.arange(N + 1), N - 1)]) + 0.05
    par = np.concatenate([X_MSR, ubar[0], xr.ravel(), xdr.ravel()])
    qp, upd = build_rti_functions(P)
    out = qp(xbar.ravel(), ubar.ravel(), par)
    H, g, bu, bl = (np.asarray(o, dtype=float) for o in out)
    return {"ubar": ubar, "xbar": xbar, "xr": xr, "xdr": xdr, "par": par, "H": H,
            "g": g.ravel(), "bu": bu.ravel(), "bl": bl.ravel(), "upd": upd}


def test_gradient_is_the_cost_gradient(problem: dict) -> None:
    ubar, xr, xdr = problem["ubar"], problem["xr"], problem["xdr"]
    nz, h = NU * (N - 1), 1e-6
    fd = np.empty(nz)
    for i in range(nz):
        e = np.zeros(nz)
        e[i] = h
        fd[i] = (ocp_cost(P, _rollout(_controls(e, ubar)), _controls(e, ubar), xr, xdr)
                 - ocp_cost(P, _rollout(_controls(-e, ubar)), _controls(-e, ubar), xr, xdr)
                 ) / (2 * h)
    np.testing.assert_allclose(problem["g"], fd, rtol=1e-5, atol=1e-6)


def test_hessian_is_gauss_newton_of_the_residuals(problem: dict) -> None:
    ubar, xr, xdr = problem["ubar"], problem["xr"], problem["xdr"]
    nz, h = NU * (N - 1), 1e-6
    r0 = _residuals(ubar, xr, xdr)
    assert 0.5 * r0 @ r0 == pytest.approx(ocp_cost(P, _rollout(ubar), ubar, xr, xdr), rel=1e-12)
    jac = np.empty((r0.size, nz))
    for i in range(nz):
        e = np.zeros(nz)
        e[i] = h
        jac[:, i] = (_residuals(_controls(e, ubar), xr, xdr)
                     - _residuals(_controls(-e, ubar), xr, xdr)) / (2 * h)
    H = problem["H"]
    np.testing.assert_allclose(H, H.T, atol=1e-12)
    np.testing.assert_allclose(H, jac.T @ jac, rtol=1e-5, atol=1e-5)
    assert np.linalg.eigvalsh(H).min() > 0.0  # the control weight makes it positive definite


def test_bounds_are_the_box_and_the_rate_limit(problem: dict) -> None:
    ubar, bu, bl = problem["ubar"], problem["bu"], problem["bl"]
    nz, drate = NU * (N - 1), P.theta_ddot_max * P.dt_ocp
    box_hi = (P.theta_dot_max - ubar[1:]).ravel()
    box_lo = (P.theta_dot_min - ubar[1:]).ravel()
    # θ̇_1 is also within one rate step of the measured θ̇ (= θ̄_0 here)
    box_hi[:2] = np.minimum(box_hi[:2], ubar[0] + drate - ubar[1])
    box_lo[:2] = np.maximum(box_lo[:2], ubar[0] - drate - ubar[1])
    np.testing.assert_allclose(bu[:nz], box_hi, atol=1e-15)
    np.testing.assert_allclose(bl[:nz], box_lo, atol=1e-15)
    rate = np.diff(ubar[1:], axis=0).ravel()
    np.testing.assert_allclose(bu[nz:], drate - rate, atol=1e-15)
    np.testing.assert_allclose(bl[nz:], -drate - rate, atol=1e-15)


def test_primal_step_is_the_rollout_to_first_order(problem: dict) -> None:
    ubar, xbar, upd = problem["ubar"], problem["xbar"], problem["upd"]
    nz = NU * (N - 1)
    x0, u0 = (np.asarray(o).ravel() for o in upd(xbar.ravel(), ubar.ravel(), problem["par"],
                                                 np.zeros(nz)))
    np.testing.assert_allclose(x0, xbar.ravel(), atol=1e-12)
    np.testing.assert_allclose(u0, ubar.ravel(), atol=1e-15)
    errs = []
    for scale in (1e-2, 5e-3):
        du = scale * np.sin(np.arange(nz))
        xnew, unew = (np.asarray(o).ravel() for o in upd(xbar.ravel(), ubar.ravel(),
                                                         problem["par"], du))
        np.testing.assert_allclose(unew, _controls(du, ubar).ravel(), atol=1e-15)
        errs.append(np.abs(xnew - _rollout(_controls(du, ubar)).ravel()).max())
    assert errs[0] < 1e-3
    assert errs[1] < 0.3 * errs[0]  # halving du quarters the error: second order
