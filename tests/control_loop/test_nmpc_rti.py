"""control_loop.nmpc_rti: the real-time iteration on a five-step horizon against optima
known in closed form (no effort at rest on a still reference; rate limit, then box limit,
when the reference is far ahead) and an independent single-shooting solve (scipy SLSQP),
its rate-constraint matrix, the compiled-library cache (hit, compiler failure, location),
the QP-failure fallback, θ̇_0 pinning and heading unwrapping. (Closed-loop tracking, IPOPT
agreement on the full horizon, compiled vs uncompiled and bad inputs are in test_nmpc.py.)"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

import control_loop.nmpc_rti as nmpc_rti
from control_loop.nmpc_ocp import NmpcParams, ocp_cost
from control_loop.nmpc_rti import RtiNmpc
from vslam.errors import ControlError

# N = 5, paper-literal θ̇_0 = θ̇_msr and command θ̇_1, uncompiled (fast to build).
LITERAL = NmpcParams(horizon_s=1.0, dt_ocp=0.2, initial_control="measured", command="next",
                     compile="never")
N = LITERAL.n_steps
DRATE = LITERAL.theta_ddot_max * LITERAL.dt_ocp  # 0.04 rad/s per OCP step


def _line(x0: float, v: float, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A reference along +x at speed v starting at x0 (time t0)."""
    tk = t0 + np.arange(N + 1) * LITERAL.dt_ocp
    xr = np.stack([x0 + v * tk, np.zeros_like(tk), np.zeros_like(tk)], axis=1)
    return xr, np.tile([v, 0.0, 0.0], (N + 1, 1))


@pytest.fixture
def rti() -> RtiNmpc:
    return RtiNmpc(LITERAL)


def test_rate_matrix_takes_successive_differences() -> None:
    """A·du lists θ̇_{k+1} − θ̇_k per side for the free controls, i.e. numpy's diff of du
    reshaped to (N−1, 2); A is (2(N−2), 2(N−1))."""
    for n in (3, 5, 8):
        A = nmpc_rti._rate_matrix(n)
        assert A.shape == (2 * (n - 2), 2 * (n - 1))
        du = np.random.default_rng(n).normal(size=2 * (n - 1))
        np.testing.assert_allclose(A @ du, np.diff(du.reshape(n - 1, 2), axis=0).ravel(),
                                   atol=1e-15)


def test_at_rest_on_a_still_reference_the_plan_is_exactly_still(rti: RtiNmpc) -> None:
    """The still plan has zero residuals, so Gauss–Newton's step is zero: θ̇ ≡ 0, x ≡ x_msr."""
    x0 = np.array([1.0, 2.0, 0.3])
    xr = np.tile(x0, (N + 1, 1))
    sol = rti.solve(x0, np.zeros(2), xr, np.zeros((N + 1, 3)))
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls, 0.0, atol=1e-12)
    np.testing.assert_allclose(sol.states, xr, atol=1e-12)


def test_a_reference_far_ahead_is_chased_at_the_rate_then_box_limit(rti: RtiNmpc) -> None:
    """Reference 2 m ahead at 1 m/s: from rest θ̇_k = 0.04k (rate limit active); from 0.78
    rad/s, 0.8 from k = 1 on (box limit active, never exceeded: daqp's active set is exact)."""
    xr, xdr = _line(2.0, 1.0)
    sol = rti.solve(np.zeros(3), np.zeros(2), xr, xdr)
    ramp = DRATE * np.arange(N)
    np.testing.assert_allclose(sol.controls, np.stack([ramp, ramp], 1), atol=1e-9)
    rti.reset()
    sol = rti.solve(np.zeros(3), np.array([0.78, 0.78]), xr, xdr)
    np.testing.assert_allclose(sol.controls, [[0.78, 0.78]] + [[0.8, 0.8]] * (N - 1),
                               atol=1e-9)
    assert np.all(sol.controls <= LITERAL.theta_dot_max + 1e-12)


def test_iterated_rti_matches_an_independent_single_shooting_solve(rti: RtiNmpc) -> None:
    """Repeated RTI steps on one problem are a full Gauss–Newton SQP; its fixed point is
    SLSQP's optimum of ``ocp_cost`` over numpy RK4 rollouts with the same limits."""
    x0, u0 = np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45])
    xr, xdr = _line(0.0, 0.3)
    p = LITERAL

    def controls(z: np.ndarray) -> np.ndarray:
        return np.vstack([u0, z.reshape(N - 1, 2)])

    def rollout(u: np.ndarray) -> np.ndarray:
        xs = [x0]
        for k in range(N):
            xs.append(p.kinematics.rk4(xs[-1], u[k], p.dt_ocp))
        return np.array(xs)

    def rate_margin(z: np.ndarray) -> np.ndarray:
        d = np.diff(controls(z), axis=0).ravel()
        return np.concatenate([DRATE - d, DRATE + d])

    ref = minimize(lambda z: ocp_cost(p, rollout(controls(z)), controls(z), xr, xdr),
                   np.tile(u0, N - 1), method="SLSQP", bounds=[(0.0, 0.8)] * (2 * N - 2),
                   constraints=[{"type": "ineq", "fun": rate_margin}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    for _ in range(10):
        sol = rti.solve(x0, u0, xr, xdr, elapsed_s=0.0)
    assert sol.status == "ok"
    np.testing.assert_allclose(sol.controls, controls(ref.x), atol=1e-6)
    assert ocp_cost(p, sol.states, sol.controls, xr, xdr) == pytest.approx(ref.fun, rel=1e-7)
    np.testing.assert_allclose(sol.states, rollout(sol.controls), atol=1e-8)


def test_commanded_mode_pins_theta0_to_the_last_command() -> None:
    """Default settings: once warm, θ̇_0 is the previous (interpolated) command, not the
    measured speeds; after reset the measurement pins θ̇_0 again."""
    solver = RtiNmpc(dataclasses.replace(LITERAL, initial_control="commanded",
                                         command="interpolate"))
    xr, xdr = _line(2.0, 1.0)
    first = solver.solve(np.zeros(3), np.array([0.3, 0.3]), xr, xdr, elapsed_s=0.05)
    u0, u1 = first.controls[0], first.controls[1]
    np.testing.assert_allclose(first.theta_dot_cmd, u0 + 0.25 * (u1 - u0), atol=1e-12)
    second = solver.solve(np.zeros(3), np.array([0.0, 0.7]), xr, xdr, elapsed_s=0.05)
    np.testing.assert_allclose(second.controls[0], first.theta_dot_cmd, atol=1e-12)
    solver.reset()
    third = solver.solve(np.zeros(3), np.array([0.0, 0.7]), xr, xdr)
    np.testing.assert_allclose(third.controls[0], [0.0, 0.7], atol=1e-12)


def test_heading_is_unwrapped_to_the_reference(rti: RtiNmpc) -> None:
    """A heading 2π off the reference's is the same pose: x_0 takes the unwrapped heading and
    the plan equals the one from the wrapped heading."""
    xr, xdr = _line(0.0, 0.3)
    a = rti.solve(np.array([0.0, 0.1, 0.05]), np.array([0.6, 0.6]), xr, xdr)
    rti.reset()
    b = rti.solve(np.array([0.0, 0.1, 0.05 - 2 * math.pi]), np.array([0.6, 0.6]), xr, xdr)
    assert b.states[0, 2] == pytest.approx(0.05, abs=1e-12)
    np.testing.assert_allclose(b.controls, a.controls, atol=1e-10)


def _failing_daqp(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Make daqp report failure (exit flag −1); returns the list its calls append to."""
    calls: list[int] = []

    def failing(*args: object) -> tuple[object, ...]:
        calls.append(1)
        return np.zeros(2 * (N - 1)), 0.0, -1, {}

    monkeypatch.setattr(nmpc_rti.daqp, "solve", failing)
    return calls


def test_a_failed_qp_keeps_the_guess_clipped_and_stays_cold(
    rti: RtiNmpc, monkeypatch: pytest.MonkeyPatch
) -> None:
    """If daqp reports failure the solve returns "qp-failed(<flag>)" with the cold-start
    plan made feasible: the reference states (x_0 = x_msr), θ̇_0 = θ̇_msr = 0 and then J⁺ of
    the 1 m/s reference (2 rad/s) reached at θ̈_max, k·0.04 rad/s, never above θ̇_max = 0.8.
    It stays cold: the next call runs the full warm-up again."""
    real = nmpc_rti.daqp.solve
    calls = _failing_daqp(monkeypatch)
    xr, xdr = _line(2.0, 1.0)
    sol = rti.solve(np.zeros(3), np.zeros(2), xr, xdr)
    assert sol.status == "qp-failed(-1)" and len(calls) == 1
    k = np.arange(sol.controls.shape[0])[:, None]
    np.testing.assert_allclose(sol.controls, np.minimum(k * DRATE, 0.8) * np.ones((1, 2)))
    assert np.all((sol.controls >= 0.0) & (sol.controls <= 0.8))
    np.testing.assert_allclose(sol.states[1:], xr[1:])
    np.testing.assert_allclose(sol.states[0], 0.0)
    counted: list[int] = []

    def counting(*args: object) -> object:
        counted.append(1)
        return real(*args)

    monkeypatch.setattr(nmpc_rti.daqp, "solve", counting)
    sol = rti.solve(np.zeros(3), np.zeros(2), xr, xdr)
    assert sol.status == "ok" and len(counted) == LITERAL.warmup_iterations


def test_a_failed_cold_qp_still_pins_theta0(monkeypatch: pytest.MonkeyPatch) -> None:
    """The OCP fixes θ̇_0 = clip(θ̇_msr) (x_0 = x_msr is kept on failure too), and the default
    "interpolate" command promises |θ̈| ≤ θ̈_max call to call; so even a failed first QP must
    return θ̇_0 = θ̇_msr = 0 and a command within θ̈_max·Δt of it, not a jump to 0.8 rad/s."""
    solver = RtiNmpc(dataclasses.replace(LITERAL, initial_control="commanded",
                                         command="interpolate"))
    _failing_daqp(monkeypatch)
    sol = solver.solve(np.zeros(3), np.zeros(2), *_line(2.0, 1.0), elapsed_s=0.0)
    assert sol.status == "qp-failed(-1)"
    np.testing.assert_allclose(sol.controls[0], 0.0)
    assert np.all(np.abs(sol.theta_dot_cmd) <= DRATE + 1e-12)


def test_compiled_library_is_cached_and_reused(tmp_path: Path) -> None:
    """The first compiled build leaves one rti_nmpc.so under cache_dir/<hash>/; a second
    build of the same problem loads it without compiling, proven by naming a compiler that
    always fails ("false") and still getting the compiled solver, with the same plan."""
    if not nmpc_rti.shutil.which("gcc") or not nmpc_rti.shutil.which("false"):
        pytest.skip("needs gcc and false on PATH")
    p = dataclasses.replace(LITERAL, compile="always", cache_dir=str(tmp_path))
    first = RtiNmpc(p)
    libs = list(tmp_path.glob("*/rti_nmpc.so"))
    assert first.compiled and len(libs) == 1
    assert not list(tmp_path.glob("*/.rti_nmpc.*"))  # no temporary left behind
    again = RtiNmpc(dataclasses.replace(p, compiler="false"))
    assert again.compiled
    xr, xdr = _line(0.0, 0.3)
    a = first.solve(np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45]), xr, xdr)
    b = again.solve(np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45]), xr, xdr)
    np.testing.assert_allclose(b.controls, a.controls, atol=1e-12)


def test_a_failing_compiler_falls_back_or_raises(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """With a compiler that exits non-zero, "auto" warns and runs uncompiled, "always" raises
    ControlError; neither leaves a library or temporary file in the cache."""
    if not nmpc_rti.shutil.which("false"):
        pytest.skip("needs false on PATH")
    p = dataclasses.replace(LITERAL, compile="auto", compiler="false", cache_dir=str(tmp_path))
    with caplog.at_level(logging.WARNING, logger="control_loop.nmpc_rti"):
        solver = RtiNmpc(p)
    assert not solver.compiled
    assert any("compiling the RTI code failed" in r.message for r in caplog.records)
    with pytest.raises(ControlError, match="compiling failed"):
        RtiNmpc(dataclasses.replace(p, compile="always"))
    assert not [f for f in tmp_path.rglob("*") if f.is_file()]


def test_cache_root_prefers_cache_dir_then_xdg_then_home(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """cache_dir wins; otherwise $XDG_CACHE_HOME/vslam-workbench/nmpc; otherwise
    ~/.cache/vslam-workbench/nmpc."""
    assert nmpc_rti._cache_root(NmpcParams(cache_dir=str(tmp_path))) == tmp_path
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert nmpc_rti._cache_root(NmpcParams()) == tmp_path / "xdg" / "vslam-workbench" / "nmpc"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert nmpc_rti._cache_root(NmpcParams()) == (
        tmp_path / "home" / ".cache" / "vslam-workbench" / "nmpc"
    )
