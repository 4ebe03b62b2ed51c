"""control_loop.nmpc_ipopt: IPOPT's multiple-shooting solve on a five-step horizon against
optima known in closed form (a robot at rest on a still reference needs no effort; a
reference far ahead is chased at the rate limit, then at the box limit), against an
independent single-shooting solve (scipy SLSQP on ``ocp_cost`` with numpy RK4 rollouts),
and its warm start, heading unwrapping, initial-control pinning and failure status.
(IPOPT/RTI agreement on the full horizon and bad-input errors are in test_nmpc.py.)"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from control_loop.nmpc_ipopt import IpoptNmpc
from control_loop.nmpc_ocp import NmpcParams, ocp_cost

# N = 5; the paper-literal variant so θ̇_0 = θ̇_msr and the command is θ̇_1.
LITERAL = NmpcParams(horizon_s=1.0, dt_ocp=0.2, ipopt_tol=1e-10,
                     initial_control="measured", command="next")
N = LITERAL.n_steps
DRATE = LITERAL.theta_ddot_max * LITERAL.dt_ocp  # 0.04 rad/s per OCP step


def _line(x0: float, v: float, p: NmpcParams = LITERAL, t0: float = 0.0
          ) -> tuple[np.ndarray, np.ndarray]:
    """A reference along +x at speed v starting at x0 (time t0)."""
    tk = t0 + np.arange(p.n_steps + 1) * p.dt_ocp
    xr = np.stack([x0 + v * tk, np.zeros_like(tk), np.zeros_like(tk)], axis=1)
    return xr, np.tile([v, 0.0, 0.0], (p.n_steps + 1, 1))


def _rollout(p: NmpcParams, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    xs = [x0]
    for k in range(u.shape[0]):
        xs.append(p.kinematics.rk4(xs[-1], u[k], p.dt_ocp))
    return np.array(xs)


@pytest.fixture(scope="module")
def literal() -> IpoptNmpc:
    return IpoptNmpc(LITERAL)


def test_at_rest_on_a_still_reference_the_optimum_is_no_effort() -> None:
    """Every cost term is ≥ 0 and all vanish for θ̇ ≡ 0, x ≡ x_msr, so that is the global
    optimum (box widened to −0.5 so the optimum is interior, not on θ̇_min = 0)."""
    solver = IpoptNmpc(dataclasses.replace(LITERAL, theta_dot_min=-0.5))
    x0 = np.array([1.0, 2.0, 0.3])
    xr = np.tile(x0, (N + 1, 1))
    sol = solver.solve(x0, np.zeros(2), xr, np.zeros((N + 1, 3)))
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls, 0.0, atol=1e-7)
    np.testing.assert_allclose(sol.states, xr, atol=1e-7)
    np.testing.assert_allclose(sol.theta_dot_cmd, 0.0, atol=1e-7)
    assert ocp_cost(LITERAL, sol.states, sol.controls, xr, np.zeros((N + 1, 3))) < 1e-12


def test_with_the_default_box_the_still_optimum_sits_on_the_lower_bound(
    literal: IpoptNmpc,
) -> None:
    """Same problem with θ̇_min = 0: the optimum θ̇ = 0 is on the bound, which IPOPT's
    interior point approaches from inside (to its 1e-8 bound relaxation)."""
    x0 = np.array([-1.0, 0.5, -2.0])
    sol = literal.solve(x0, np.zeros(2), np.tile(x0, (N + 1, 1)), np.zeros((N + 1, 3)))
    literal.reset()
    assert sol.status == "ok"
    # IPOPT relaxes bounds by bound_relax_factor = 1e-8 (its default), so allow -1e-7
    assert np.all(sol.controls >= -1e-7) and np.all(sol.controls < 1e-4)


def test_a_reference_far_ahead_is_chased_at_the_rate_limit(literal: IpoptNmpc) -> None:
    """From rest with the reference 2 m ahead at 1 m/s, the best plan accelerates both wheels
    as hard as allowed: θ̇_k = k·θ̈_max·Δt = 0.04k (the rate bound active at every step)."""
    literal.reset()
    xr, xdr = _line(2.0, 1.0)
    sol = literal.solve(np.zeros(3), np.zeros(2), xr, xdr)
    literal.reset()
    assert sol.status == "ok"
    ramp = DRATE * np.arange(N)
    np.testing.assert_allclose(sol.controls, np.stack([ramp, ramp], 1), atol=1e-6)
    np.testing.assert_allclose(sol.theta_dot_cmd, [DRATE, DRATE], atol=1e-6)  # "next" = θ̇_1


def test_near_top_speed_the_plan_rides_the_box_limit(literal: IpoptNmpc) -> None:
    """Starting at 0.78 rad/s with the reference far ahead, θ̇ rises to θ̇_max = 0.8 and stays
    there (the box active, not exceeded)."""
    literal.reset()
    xr, xdr = _line(2.0, 1.0)
    sol = literal.solve(np.zeros(3), np.array([0.78, 0.78]), xr, xdr)
    literal.reset()
    expect = np.array([[0.78, 0.78]] + [[0.8, 0.8]] * (N - 1))
    np.testing.assert_allclose(sol.controls, expect, atol=1e-6)
    # IPOPT relaxes bounds by bound_relax_factor = 1e-8 (its default), so allow 1e-7
    assert np.all(sol.controls <= LITERAL.theta_dot_max + 1e-7)


def test_matches_an_independent_single_shooting_solve(literal: IpoptNmpc) -> None:
    """Lateral offset and heading error on a 0.3 m/s line: SLSQP over θ̇_1…θ̇_{N−1} on
    ``ocp_cost`` of numpy RK4 rollouts, with the same box and rate limits, finds the same
    optimum; IPOPT's states are the rollout of its controls (shooting gaps closed)."""
    x0, u0 = np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45])
    xr, xdr = _line(0.0, 0.3)

    def controls(z: np.ndarray) -> np.ndarray:
        return np.vstack([u0, z.reshape(N - 1, 2)])

    def cost(z: np.ndarray) -> float:
        u = controls(z)
        return ocp_cost(LITERAL, _rollout(LITERAL, x0, u), u, xr, xdr)

    def rate_margin(z: np.ndarray) -> np.ndarray:
        d = np.diff(controls(z), axis=0).ravel()
        return np.concatenate([DRATE - d, DRATE + d])

    ref = minimize(cost, np.tile(u0, N - 1), method="SLSQP", bounds=[(0.0, 0.8)] * (2 * N - 2),
                   constraints=[{"type": "ineq", "fun": rate_margin}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    literal.reset()
    sol = literal.solve(x0, u0, xr, xdr)
    literal.reset()
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls, controls(ref.x), atol=1e-5)
    assert ocp_cost(LITERAL, sol.states, sol.controls, xr, xdr) == pytest.approx(ref.fun,
                                                                                 rel=1e-6)
    np.testing.assert_allclose(sol.states, _rollout(LITERAL, x0, sol.controls), atol=1e-8)
    np.testing.assert_allclose(sol.states[0], x0)
    np.testing.assert_allclose(sol.controls[0], u0)


def test_warm_start_converges_to_the_cold_solution(literal: IpoptNmpc) -> None:
    """The optimum does not depend on the initial point: a solve warm-started from the
    previous plan shifted by 0.05 s equals a cold solve of the same (moved-on) problem."""
    x0, u0 = np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45])
    literal.reset()
    literal.solve(x0, u0, *_line(0.0, 0.3))
    x1 = np.array([0.016, 0.2, 0.1])
    warm = literal.solve(x1, u0, *_line(0.0, 0.3, t0=0.05), elapsed_s=0.05)
    literal.reset()
    cold = literal.solve(x1, u0, *_line(0.0, 0.3, t0=0.05))
    literal.reset()
    assert warm.status == cold.status == "ok"
    np.testing.assert_allclose(warm.controls, cold.controls, atol=1e-7)
    np.testing.assert_allclose(warm.states, cold.states, atol=1e-7)


def test_heading_is_unwrapped_to_the_reference(literal: IpoptNmpc) -> None:
    """A measured heading 2π away from the reference's is the same pose: the solve pins
    x_0 to the unwrapped heading and gives the same plan as the wrapped one."""
    xr, xdr = _line(0.0, 0.3)
    u0 = np.array([0.6, 0.6])
    literal.reset()
    a = literal.solve(np.array([0.0, 0.1, 0.05]), u0, xr, xdr)
    literal.reset()
    b = literal.solve(np.array([0.0, 0.1, 0.05 + 2 * math.pi]), u0, xr, xdr)
    literal.reset()
    assert b.states[0, 2] == pytest.approx(0.05, abs=1e-12)
    np.testing.assert_allclose(b.controls, a.controls, atol=1e-8)


def test_measured_speeds_are_clipped_into_the_box(literal: IpoptNmpc) -> None:
    """θ̇_msr outside [0, 0.8] becomes θ̇_0 clipped (0.9 → 0.8, −0.2 → 0), keeping it feasible."""
    literal.reset()
    sol = literal.solve(np.zeros(3), np.array([0.9, -0.2]), *_line(0.0, 0.3))
    literal.reset()
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls[0], [0.8, 0.0], atol=1e-12)
    assert np.all(np.abs(np.diff(sol.controls, axis=0)) <= DRATE + 1e-7)


def test_commanded_mode_pins_theta0_to_the_last_interpolated_command() -> None:
    """Default settings: the command is θ̇_0 + (θ̇_1 − θ̇_0)·elapsed/Δt, and the next solve
    starts from that command rather than from the (different) measured speeds."""
    p = dataclasses.replace(LITERAL, initial_control="commanded", command="interpolate")
    solver = IpoptNmpc(p)
    xr, xdr = _line(2.0, 1.0)
    first = solver.solve(np.zeros(3), np.array([0.3, 0.3]), xr, xdr, elapsed_s=0.05)
    u0, u1 = first.controls[0], first.controls[1]
    np.testing.assert_allclose(first.theta_dot_cmd, u0 + 0.25 * (u1 - u0), atol=1e-12)
    second = solver.solve(np.zeros(3), np.array([0.0, 0.7]), xr, xdr, elapsed_s=0.05)
    np.testing.assert_allclose(second.controls[0], first.theta_dot_cmd, atol=1e-12)
    solver.reset()  # forgets the command: θ̇_msr pins θ̇_0 again
    third = solver.solve(np.zeros(3), np.array([0.0, 0.7]), xr, xdr)
    np.testing.assert_allclose(third.controls[0], [0.0, 0.7], atol=1e-12)


def test_an_unconverged_solve_reports_ipopts_status() -> None:
    """One IPOPT iteration cannot converge the offset problem: status names IPOPT's return
    status instead of "ok", while the plan still honours x_0 and θ̇_0."""
    solver = IpoptNmpc(dataclasses.replace(LITERAL, ipopt_max_iter=1))
    x0, u0 = np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45])
    sol = solver.solve(x0, u0, *_line(0.0, 0.3))
    assert sol.status == "Maximum_Iterations_Exceeded"
    np.testing.assert_allclose(sol.states[0], x0)
    np.testing.assert_allclose(sol.controls[0], u0)
