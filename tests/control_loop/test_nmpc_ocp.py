"""control_loop.nmpc_ocp: the OCP objective against a hand evaluation on a two-step
horizon, the settings' validation and geometry, angle unwrapping, the cold-start reference
controls (J⁺ of a known twist), the issued command, input checks and the warm-start shift
on plans whose shifted values are known. (Problem size, the horizon/bounds/compile checks
and the objective's use in the solvers are in test_nmpc.py and test_nmpc_qp.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.nmpc_ocp import (
    NmpcParams,
    check_inputs,
    issue_command,
    next_period,
    ocp_cost,
    reference_controls,
    shift_plan,
    unwrap_to,
)
from control_loop.robot import RobotParams
from vslam.errors import ControlError

P2 = NmpcParams(horizon_s=0.4, dt_ocp=0.2)  # N = 2


def test_ocp_cost_matches_hand_evaluation_on_two_steps() -> None:
    """N = 2: cost = ½(‖x₁−x₁ʳ‖²_Qx + ‖f(x₁,θ̇₁)−ẋ₁ʳ‖²_Qẋ + ‖θ̇₁‖²_R) + ‖x₂−x₂ʳ‖²_QxN with
    f = (v cos α, v sin α, ω), v = r(θ̇_R+θ̇_L)/2, ω = r(θ̇_R−θ̇_L)/(2c), r = 0.5, c = 0.9."""
    states = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.3], [0.4, -0.1, 0.5]])
    controls = np.array([[0.3, 0.2], [0.6, 0.4]])
    xr = np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.1], [0.5, 0.0, 0.2]])
    xdr = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.05], [9.0, 9.0, 9.0]])
    v = 0.5 * (0.6 + 0.4) / 2  # 0.25 m/s
    w = 0.5 * (0.6 - 0.4) / (2 * 0.9)  # 1/18 rad/s
    f1 = np.array([v * math.cos(0.3), v * math.sin(0.3), w])
    ex1, ed1, ex2 = states[1] - xr[1], f1 - xdr[1], states[2] - xr[2]
    stage = (20 * ex1[0] ** 2 + 20 * ex1[1] ** 2 + 12 * ex1[2] ** 2
             + ed1 @ ed1  # Q_ẋ = I
             + 0.2 * 0.6**2 + 0.2 * 0.4**2)
    terminal = 20 * ex2[0] ** 2 + 20 * ex2[1] ** 2 + 12 * ex2[2] ** 2
    assert ocp_cost(P2, states, controls, xr, xdr) == pytest.approx(0.5 * stage + terminal,
                                                                    rel=1e-14)


def test_ocp_cost_ignores_stage_zero_and_the_terminal_rate() -> None:
    """x₀ and θ̇₀ are fixed by the measurement and ẋ_Nʳ has no θ̇_N to meet: changing them
    leaves the cost unchanged; a plan that sits still on a still reference costs exactly 0."""
    rng = np.random.default_rng(0)
    states, controls = rng.normal(size=(3, 3)), rng.uniform(0, 0.8, (2, 2))
    xr, xdr = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    base = ocp_cost(P2, states, controls, xr, xdr)
    s2, u2, d2 = states.copy(), controls.copy(), xdr.copy()
    s2[0] += 5.0
    u2[0] += 0.3
    d2[0] -= 1.0
    d2[2] += 7.0
    assert ocp_cost(P2, s2, u2, xr, d2) == pytest.approx(base, rel=1e-14)
    pose = np.tile([1.0, -2.0, 0.4], (3, 1))
    assert ocp_cost(P2, pose, np.zeros((2, 2)), pose, np.zeros((3, 3))) == 0.0


def test_params_reject_each_bad_field() -> None:
    """Every validated field raises a ControlError naming it (fields test_nmpc.py leaves out)."""
    cases = {
        "dt_ocp": {"dt_ocp": 0.0},
        "wheel_radius": {"wheel_radius": -0.5},
        "half_track": {"half_track": float("nan")},
        "theta_ddot_max": {"theta_ddot_max": 0.0},
        "period_s": {"period_s": -1e-3},
        "q_x": {"q_x": (1.0, -1.0, 1.0)},
        "q_xdot": {"q_xdot": (1.0, float("inf"), 1.0)},
        "r": {"r": (0.2, 0.0)},
        "initial_control": {"initial_control": "guessed"},
        "command": {"command": "hold"},
    }
    for name, kw in cases.items():
        with pytest.raises(ControlError, match=f"NmpcParams.{name}"):
            NmpcParams(**kw)  # type: ignore[arg-type]
    with pytest.raises(ControlError, match="horizon_s"):
        NmpcParams(horizon_s=0.2, dt_ocp=0.2)  # N = 1 < 2


def test_for_robot_takes_geometry_and_kinematics_follow() -> None:
    """for_robot copies r and c; the prediction model's twist gains are r/2 and r/(2c)."""
    p = NmpcParams.for_robot(RobotParams(wheel_radius=0.4, half_track=1.0), dt_ocp=0.1)
    assert (p.wheel_radius, p.half_track, p.dt_ocp, p.n_steps) == (0.4, 1.0, 0.1, 40)
    assert p.kinematics.kv == pytest.approx(0.2) and p.kinematics.kw == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("angle", "ref", "expected"),
    [
        (0.1, 0.0, 0.1),
        (0.1 + 2 * math.pi, 0.0, 0.1),
        (-0.1 - 4 * math.pi, 0.0, -0.1),
        (3.0, -3.0, 3.0 - 2 * math.pi),  # closer to -3 by going the short way round
        (0.0, 10 * math.pi + 0.5, 10 * math.pi),
    ],
)
def test_unwrap_to_lands_within_pi_of_the_reference(angle: float, ref: float,
                                                    expected: float) -> None:
    """The result differs from ``angle`` by a multiple of 2π and lies within π of ``ref``."""
    out = unwrap_to(angle, ref)
    assert out == pytest.approx(expected, abs=1e-12)
    assert abs(out - ref) <= math.pi + 1e-12
    k = (out - angle) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


def test_reference_controls_invert_the_reference_twist_and_clip() -> None:
    """J⁺ of (v, ω): θ̇ = ((v + cω)/r, (v − cω)/r) with v = ẋ cos α + ẏ sin α; at v = 0.3,
    ω = 0.1 that is (0.78, 0.42); a 1 m/s reference clips to θ̇_max = 0.8; reversing clips to 0."""
    p = NmpcParams(horizon_s=0.6, dt_ocp=0.2)  # N = 3
    a = 0.7
    xr = np.array([[0.0, 0.0, a]] * 4)
    xdr = np.array([[0.3 * math.cos(a), 0.3 * math.sin(a), 0.1],
                    [math.cos(a), math.sin(a), 0.0],
                    [-0.2 * math.cos(a), -0.2 * math.sin(a), 0.0],
                    [9.0, 9.0, 9.0]])
    u = reference_controls(p, xr, xdr)
    assert u.shape == (3, 2)
    np.testing.assert_allclose(u, [[0.78, 0.42], [0.8, 0.8], [0.0, 0.0]], atol=1e-12)


def test_next_period_uses_elapsed_time_when_positive() -> None:
    """A positive elapsed time is the period estimate; None, 0 or negative fall back to period_s."""
    p = NmpcParams(period_s=0.004)
    assert next_period(p, 0.02) == 0.02
    assert next_period(p, None) == next_period(p, 0.0) == next_period(p, -1.0) == 0.004


def test_issue_command_next_and_interpolate() -> None:
    """"next" sends a copy of θ̇₁; "interpolate" sends θ̇₀ + (θ̇₁ − θ̇₀)·elapsed/Δt, capped
    at θ̇₁ and floored at θ̇₀ (Δt = 0.2: elapsed 0.05 is a quarter of the way)."""
    u0, u1 = np.array([0.2, 0.4]), np.array([0.6, 0.0])
    nxt = issue_command(NmpcParams(command="next"), u0, u1, 0.05)
    np.testing.assert_array_equal(nxt, u1)
    assert nxt is not u1
    p = NmpcParams(command="interpolate")
    np.testing.assert_allclose(issue_command(p, u0, u1, 0.05), [0.3, 0.3])
    np.testing.assert_allclose(issue_command(p, u0, u1, 1.0), u1)
    np.testing.assert_allclose(issue_command(p, u0, u1, -0.1), u0)


def test_check_inputs_converts_and_rejects_by_name() -> None:
    """Lists come back as float64 arrays of the same values; each wrong shape or NaN names the
    offending input."""
    N = P2.n_steps
    ref = np.zeros((N + 1, 3)).tolist()
    out = check_inputs(P2, [1, 2, 3], [0, 0], ref, ref)
    assert all(a.dtype == np.float64 for a in out)
    np.testing.assert_array_equal(out[0], [1.0, 2.0, 3.0])
    good = (np.zeros(3), np.zeros(2), np.zeros((N + 1, 3)), np.zeros((N + 1, 3)))
    names = ("x_msr", "theta_dot_msr", "ref_states", "ref_rates")
    for i, name in enumerate(names):
        bad = list(good)
        bad[i] = np.zeros((*good[i].shape[:-1], good[i].shape[-1] + 1))
        with pytest.raises(ControlError, match=f"NMPC {name}: expected shape"):
            check_inputs(P2, *bad)
        bad[i] = np.full(good[i].shape, np.nan)
        with pytest.raises(ControlError, match=f"NMPC {name}: expected finite"):
            check_inputs(P2, *bad)


def test_shift_plan_moves_a_linear_plan_exactly_and_holds_the_tail() -> None:
    """On a plan linear in k (a_k = 2k + 1 per column) a shift by s steps gives
    a_k = 2(k + s) + 1 wherever k + s lies inside the plan (linear interpolation is exact);
    the samples beyond the end are held at the last value."""
    base = np.stack([2.0 * np.arange(6) + 1.0, -np.arange(6.0)], axis=1)
    for s in (0.25, 1.0, 2.5):
        a = base.copy()
        shift_plan(a, s)
        k = np.arange(6)
        inside = k + s <= 5
        np.testing.assert_allclose(a[inside, 0], 2.0 * (k[inside] + s) + 1.0, atol=1e-12)
        np.testing.assert_allclose(a[inside, 1], -(k[inside] + s), atol=1e-12)
        np.testing.assert_allclose(a[~inside], np.tile(base[-1], (int((~inside).sum()), 1)))


def test_shift_plan_zero_is_a_no_op_and_huge_shifts_saturate() -> None:
    """frac ≤ 0 leaves the plan as is; a shift past the end fills it with the last sample."""
    a = np.arange(5.0)
    shift_plan(a, 0.0)
    shift_plan(a, -1.0)
    np.testing.assert_array_equal(a, np.arange(5.0))
    shift_plan(a, 50.0)
    np.testing.assert_array_equal(a, np.full(5, 4.0))
