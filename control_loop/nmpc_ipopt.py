"""The fully converged NMPC reference: the multiple-shooting NLP of
:mod:`control_loop.nmpc` solved by IPOPT through CasADi, warm-started from the previous
solution."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from control_loop.nmpc_ocp import (
    NU,
    NX,
    NmpcParams,
    NmpcSolution,
    check_inputs,
    issue_command,
    next_period,
    reference_controls,
    shift_plan,
    unwrap_to,
)
from control_loop.plant import FloatArray

__all__ = ["IpoptNmpc"]


class IpoptNmpc:
    """Fully converged reference: the multiple-shooting NLP solved by IPOPT (exact Hessian),
    warm-started from the previous solution shifted by the elapsed time, primal and dual."""

    def __init__(self, params: NmpcParams | None = None) -> None:
        self.params = params if params is not None else NmpcParams()
        p = self.params
        N = p.n_steps
        kin = p.kinematics
        xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        F = ca.Function("F", [xs, us], [kin.rk4_casadi(xs, us, p.dt_ocp)])
        z = ca.SX.sym("z", p.decision_size)
        par = ca.SX.sym("p", 6 * (N + 1))
        xr = ca.reshape(par[: 3 * (N + 1)], 3, N + 1)
        xdr = ca.reshape(par[3 * (N + 1) :], 3, N + 1)
        X = [z[5 * k : 5 * k + 3] for k in range(N + 1)]
        U = [z[5 * k + 3 : 5 * k + 5] for k in range(N)]
        qx, qxn = ca.DM(p.q_x), ca.DM(p.q_xn)
        qd, rr = ca.DM(p.q_xdot), ca.DM(p.r)
        J = 0
        for k in range(1, N):
            ex = X[k] - xr[:, k]
            ed = kin.rate_casadi(X[k], U[k]) - xdr[:, k]
            J += 0.5 * (ca.dot(qx * ex, ex) + ca.dot(qd * ed, ed) + ca.dot(rr * U[k], U[k]))
        exn = X[N] - xr[:, N]
        J += ca.dot(qxn * exn, exn)
        g = [X[k + 1] - F(X[k], U[k]) for k in range(N)]
        g += [U[k + 1] - U[k] for k in range(N - 1)]
        nlp = {"x": z, "p": par, "f": J, "g": ca.vertcat(*g)}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": p.ipopt_tol,
            "ipopt.max_iter": p.ipopt_max_iter,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-4,
        }
        self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        drate = p.theta_ddot_max * p.dt_ocp
        self._lbg = np.concatenate([np.zeros(3 * N), np.full(2 * (N - 1), -drate)])
        self._ubg = np.concatenate([np.zeros(3 * N), np.full(2 * (N - 1), drate)])
        lbx = np.full(p.decision_size, -np.inf)
        ubx = np.full(p.decision_size, np.inf)
        for k in range(N):
            lbx[5 * k + 3 : 5 * k + 5] = p.theta_dot_min
            ubx[5 * k + 3 : 5 * k + 5] = p.theta_dot_max
        self._lbx, self._ubx = lbx, ubx
        self.reset()

    @property
    def n_decision(self) -> int:
        """Number of NLP decision variables as IPOPT sees them (5N + 3)."""
        return int(self._solver.size1_in("x0"))

    def reset(self) -> None:
        """Forget the warm start."""
        self._z: FloatArray | None = None
        self._lam_x: FloatArray | None = None
        self._lam_g: FloatArray | None = None
        self._last_cmd: FloatArray | None = None

    def solve(
        self,
        x_msr: FloatArray,
        theta_dot_msr: FloatArray,
        ref_states: FloatArray,
        ref_rates: FloatArray,
        elapsed_s: float | None = None,
    ) -> NmpcSolution:
        """Solve the NLP to convergence from the measured state (see module docstring)."""
        p = self.params
        N = p.n_steps
        x_msr, u_msr, xr, xdr = check_inputs(p, x_msr, theta_dot_msr, ref_states, ref_rates)
        t0 = time.perf_counter()
        x0 = x_msr.copy()
        x0[2] = unwrap_to(x0[2], xr[0, 2])
        if p.initial_control == "commanded" and self._last_cmd is not None:
            u_msr = self._last_cmd
        u0 = np.clip(u_msr, p.theta_dot_min, p.theta_dot_max)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:3] = ubx[:3] = x0
        lbx[3:5] = ubx[3:5] = u0
        if self._z is None:
            guess = np.zeros(p.decision_size)
            uref = reference_controls(p, xr, xdr)
            for k in range(N + 1):
                guess[5 * k : 5 * k + 3] = xr[k]
            for k in range(N):
                guess[5 * k + 3 : 5 * k + 5] = uref[k]
            lam_x = np.zeros(p.decision_size)
            lam_g = np.zeros(self._lbg.size)
        else:
            frac = (p.period_s if elapsed_s is None else elapsed_s) / p.dt_ocp
            guess = _shift_z(self._z, N, frac)
            lam_x, lam_g = self._lam_x, self._lam_g
        guess[:3], guess[3:5] = x0, u0
        par = np.concatenate([xr.ravel(order="C"), xdr.ravel(order="C")])
        # CasADi reshape is column-major: column k of the 3×(N+1) matrix = xr[k].
        sol = self._solver(
            x0=guess,
            p=par,
            lbx=lbx,
            ubx=ubx,
            lbg=self._lbg,
            ubg=self._ubg,
            lam_x0=lam_x,
            lam_g0=lam_g,
        )
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).ravel()
        status = "ok" if stats.get("success", False) else str(stats.get("return_status"))
        if not np.all(np.isfinite(z)):
            status = "non-finite"
            z = guess
        else:
            self._z = z
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
        states, controls = _split_z(z, N)
        ms = (time.perf_counter() - t0) * 1e3
        cmd = issue_command(p, controls[0], controls[1], next_period(p, elapsed_s))
        self._last_cmd = cmd.copy()
        return NmpcSolution(cmd, states, controls, ms, status)


def _split_z(z: FloatArray, N: int) -> tuple[FloatArray, FloatArray]:
    """The decision vector z as states (N+1, 3) and controls (N, 2)."""
    states = np.stack([z[5 * k : 5 * k + 3] for k in range(N + 1)])
    controls = np.stack([z[5 * k + 3 : 5 * k + 5] for k in range(N)])
    return states, controls


def _join_z(states: FloatArray, controls: FloatArray) -> FloatArray:
    """States and controls interleaved back into z (the inverse of ``_split_z``)."""
    N = controls.shape[0]
    z = np.empty(5 * N + 3)
    for k in range(N):
        z[5 * k : 5 * k + 3] = states[k]
        z[5 * k + 3 : 5 * k + 5] = controls[k]
    z[5 * N :] = states[N]
    return z


def _shift_z(z: FloatArray, N: int, frac: float) -> FloatArray:
    """z with its plan moved ``frac`` OCP steps forward (the warm start)."""
    states, controls = _split_z(z, N)
    shift_plan(states, frac)
    shift_plan(controls, frac)
    return _join_z(states, controls)
