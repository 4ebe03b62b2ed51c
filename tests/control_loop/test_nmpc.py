"""Tests of the multiple-shooting NMPC: problem size, model, bounds, convergence on a straight
reference, IPOPT/RTI agreement, and the compiled/uncompiled paths."""

from __future__ import annotations

import dataclasses
import logging
import math

import casadi as ca
import numpy as np
import pytest

from control_loop.nmpc import (
    IpoptNmpc,
    NmpcParams,
    RtiNmpc,
    make_solver,
    ocp_cost,
)
from control_loop.reference import lemniscate_path
from control_loop.robot import RobotParams, se2_rate
from vslam.errors import ControlError

TOL = 1e-6


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("nmpc-cache"))


@pytest.fixture(scope="module")
def params(cache_dir: str) -> NmpcParams:
    return NmpcParams(cache_dir=cache_dir)


@pytest.fixture(scope="module")
def rti(params: NmpcParams) -> RtiNmpc:
    return RtiNmpc(params)


@pytest.fixture(scope="module")
def ipopt(params: NmpcParams) -> IpoptNmpc:
    return IpoptNmpc(params)


@pytest.fixture(scope="module")
def measured(cache_dir: str) -> NmpcParams:
    """The paper-literal variant: θ̇_0 = θ̇_msr, command θ̇_1."""
    return NmpcParams(cache_dir=cache_dir, initial_control="measured", command="next")


def straight_ref(p: NmpcParams, t0: float, v: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    tk = t0 + np.arange(p.n_steps + 1) * p.dt_ocp
    xr = np.stack([v * tk, np.zeros_like(tk), np.zeros_like(tk)], axis=1)
    return xr, np.tile([v, 0.0, 0.0], (p.n_steps + 1, 1))


def rk4_numpy(x: np.ndarray, u: np.ndarray, dt: float, rp: RobotParams) -> np.ndarray:
    """Independent RK4 on the robot module's numpy kinematics."""

    def f(s: np.ndarray) -> np.ndarray:
        return se2_rate(s, u, rp)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def check_bounds(p: NmpcParams, controls: np.ndarray) -> None:
    assert np.all(controls[1:] >= p.theta_dot_min - TOL)
    assert np.all(controls[1:] <= p.theta_dot_max + TOL)
    rates = np.diff(controls, axis=0) / p.dt_ocp
    assert np.all(np.abs(rates) <= p.theta_ddot_max + 1e-5)


def test_decision_vector_is_5n_plus_3(ipopt: IpoptNmpc) -> None:
    p = ipopt.params
    assert p.n_steps == 20
    assert p.decision_size == 5 * 20 + 3
    assert ipopt.n_decision == 5 * p.n_steps + 3
    q = NmpcParams(horizon_s=1.0, dt_ocp=0.05)
    assert (q.n_steps, q.decision_size) == (20, 103)
    assert NmpcParams(horizon_s=2.0, dt_ocp=0.1).n_steps == 20


def test_params_validation() -> None:
    with pytest.raises(ControlError, match="horizon_s"):
        NmpcParams(horizon_s=4.1, dt_ocp=0.2)
    with pytest.raises(ControlError, match="theta_dot_min"):
        NmpcParams(theta_dot_min=0.9)
    with pytest.raises(ControlError, match="compile"):
        NmpcParams(compile="sometimes")  # type: ignore[arg-type]
    with pytest.raises(ControlError, match="solver"):
        make_solver("osqp", NmpcParams())  # type: ignore[arg-type]


def test_casadi_model_matches_robot_kinematics_and_closed_form_arc() -> None:
    rp = RobotParams()
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [rp.kinematics.rate_casadi(x, u)])
    rng = np.random.default_rng(1)
    for _ in range(5):
        pose = rng.uniform(-3, 3, 3)
        th = rng.uniform(0, 0.8, 2)
        np.testing.assert_allclose(
            np.asarray(f(pose, th)).ravel(), se2_rate(pose, th, rp), atol=1e-12
        )
    # Constant wheel speeds drive a circle of radius R = c (θ_R + θ_L) / (θ_R − θ_L).
    th = np.array([0.7, 0.3])
    dt, T = 0.2, 6.0
    F = ca.Function("F", [x, u], [rp.kinematics.rk4_casadi(x, u, dt)])
    s = np.zeros(3)
    for _ in range(round(T / dt)):
        s = np.asarray(F(s, th)).ravel()
    w = rp.wheel_radius * (th[0] - th[1]) / (2 * rp.half_track)
    R = rp.half_track * (th[0] + th[1]) / (th[0] - th[1])
    exact = np.array([R * math.sin(w * T), R * (1 - math.cos(w * T)), w * T])
    np.testing.assert_allclose(s, exact, atol=1e-5)


def test_rti_straight_reference_with_offset_converges_within_bounds(rti: RtiNmpc) -> None:
    p = rti.params
    rp = RobotParams()
    rti.reset()
    period = 0.02
    x = np.array([0.0, 0.3, 0.15])  # 0.3 m lateral offset, 8.6° heading error
    th = np.zeros(2)
    cmds = [th.copy()]
    errs = []
    for i in range(int(40.0 / period)):
        t = i * period
        xr, xdr = straight_ref(p, t)
        sol = rti.solve(x, th, xr, xdr, elapsed_s=period if i else 0.0)
        assert sol.status == "ok"
        assert sol.states.shape == (p.n_steps + 1, 3)
        assert sol.controls.shape == (p.n_steps, 2)
        check_bounds(p, sol.controls)
        np.testing.assert_allclose(sol.states[0], x, atol=1e-9)  # x_0 = x_msr
        th = sol.theta_dot_cmd
        cmds.append(th.copy())
        x = rk4_numpy(x, th, period, rp)
        errs.append(math.hypot(x[0] - 0.3 * (t + period), x[1]))
    cmds_a = np.array(cmds)
    assert np.all(cmds_a >= -TOL) and np.all(cmds_a <= p.theta_dot_max + TOL)
    # The issued command (default "interpolate") obeys |θ̈| ≤ 0.2 rad/s² call to call.
    assert np.max(np.abs(np.diff(cmds_a, axis=0))) / period <= p.theta_ddot_max + 1e-5
    assert errs[-1] < 0.02
    assert abs(x[2]) < 0.01
    assert max(errs[-100:]) < 0.03


def test_measured_initial_control_pins_theta0(measured: NmpcParams) -> None:
    p = measured
    solver = RtiNmpc(p)
    xr, xdr = straight_ref(p, 0.0)
    x0, th0 = np.array([0.0, 0.2, 0.0]), np.array([0.5, 0.55])
    sol = solver.solve(x0, th0, xr, xdr)
    np.testing.assert_allclose(sol.controls[0], th0, atol=1e-9)
    np.testing.assert_allclose(sol.states[0], x0, atol=1e-9)
    np.testing.assert_allclose(sol.theta_dot_cmd, sol.controls[1])
    assert np.all(np.abs(sol.controls[1] - th0) <= p.theta_ddot_max * p.dt_ocp + 1e-6)
    # A measurement outside the box is clipped before it becomes θ̇_0 (stays feasible).
    sol = solver.solve(x0, np.array([0.9, -0.1]), xr, xdr)
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls[0], [0.8, 0.0], atol=1e-9)


def test_ipopt_and_rti_agree_on_converged_problem(measured: NmpcParams) -> None:
    p = measured
    rti = RtiNmpc(p)
    # IPOPT's default tol (1e-8) leaves ~4e-5 on controls at active rate bounds (barrier).
    ipopt = IpoptNmpc(dataclasses.replace(p, ipopt_tol=1e-12))
    ref = lemniscate_path()
    t0 = 40.0  # inside a tight turn of the first lobe
    xr, xdr = ref.horizon(t0, p.dt_ocp, p.n_steps)
    x0 = xr[0] + np.array([0.1, -0.15, 0.05])
    th0 = ref.wheel_speeds(np.array([t0]))[0]
    s_ip = ipopt.solve(x0, th0, xr, xdr)
    assert s_ip.status == "ok"
    for _ in range(40):  # RTI iterated on the same problem = full Gauss-Newton SQP
        s_rt = rti.solve(x0, th0, xr, xdr, elapsed_s=0.0)
    np.testing.assert_allclose(s_rt.controls, s_ip.controls, atol=1e-6)
    np.testing.assert_allclose(s_rt.states, s_ip.states, atol=1e-6)
    c_ip = ocp_cost(p, s_ip.states, s_ip.controls, xr, xdr)
    c_rt = ocp_cost(p, s_rt.states, s_rt.controls, xr, xdr)
    assert c_rt == pytest.approx(c_ip, rel=1e-6)
    check_bounds(p, s_ip.controls)
    check_bounds(p, s_rt.controls)
    # Multiple-shooting continuity of the converged plan.
    rp = RobotParams()
    for k in range(p.n_steps):
        np.testing.assert_allclose(
            rk4_numpy(s_rt.states[k], s_rt.controls[k], p.dt_ocp, rp),
            s_rt.states[k + 1],
            atol=1e-6,
        )


def test_uncompiled_fallback_matches_compiled(
    rti: RtiNmpc, cache_dir: str, caplog: pytest.LogCaptureFixture
) -> None:
    assert rti.compiled
    never = RtiNmpc(NmpcParams(cache_dir=cache_dir, compile="never"))
    assert not never.compiled
    with caplog.at_level(logging.WARNING, logger="control_loop.nmpc"):
        missing = RtiNmpc(NmpcParams(cache_dir=cache_dir, compiler="no-such-cc-xyz"))
    assert not missing.compiled
    assert any("no C compiler" in r.message for r in caplog.records)
    with pytest.raises(ControlError, match="compiler"):
        RtiNmpc(NmpcParams(cache_dir=cache_dir, compiler="no-such-cc-xyz", compile="always"))
    p = rti.params
    xr, xdr = straight_ref(p, 1.0)
    x0, th0 = np.array([0.2, -0.1, 0.05]), np.array([0.4, 0.5])
    sols = []
    for solver in (rti, never, missing):
        solver.reset()
        sols.append(solver.solve(x0, th0, xr, xdr))
    for s in sols[1:]:
        np.testing.assert_allclose(s.controls, sols[0].controls, atol=1e-10)
        np.testing.assert_allclose(s.theta_dot_cmd, sols[0].theta_dot_cmd, atol=1e-10)


def test_bad_inputs_raise(rti: RtiNmpc, ipopt: IpoptNmpc) -> None:
    p = rti.params
    xr, xdr = straight_ref(p, 0.0)
    with pytest.raises(ControlError, match="ref_states"):
        rti.solve(np.zeros(3), np.zeros(2), xr[:-1], xdr)
    with pytest.raises(ControlError, match="finite"):
        rti.solve(np.array([np.nan, 0, 0]), np.zeros(2), xr, xdr)
    with pytest.raises(ControlError, match="x_msr"):
        ipopt.solve(np.zeros(2), np.zeros(2), xr, xdr)
