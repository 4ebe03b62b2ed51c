"""The real-time iteration's symbolic step (CasADi): the Gauss–Newton QP of the
multiple-shooting OCP at a warm start, condensed onto the free control increments, and the
full primal step it defines. :func:`build_rti_functions` wires the pieces into the two
CasADi functions :class:`control_loop.nmpc_rti.RtiNmpc` compiles and calls."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from control_loop.nmpc_ocp import NU, NX, NmpcParams

__all__ = ["build_rti_functions"]


@dataclass(frozen=True)
class _Symbols:
    """The RTI functions' symbolic inputs and per-step views of them."""

    xb: ca.SX
    ub: ca.SX
    par: ca.SX
    du: ca.SX
    X: list[ca.SX]
    U: list[ca.SX]
    x_msr: ca.SX
    u_msr: ca.SX
    XR: list[ca.SX]
    XDR: list[ca.SX]


@dataclass(frozen=True)
class _Linearisation:
    """Dynamics along the warm start (x_{k+1} ≈ A_k x_k + B_k u_k + d_k) and the
    Gauss–Newton cost blocks: Hessian blocks Q, S, R and gradients q, r per step."""

    A: list[ca.SX]
    B: list[ca.SX]
    d: list[ca.SX]
    Q: list[ca.SX]
    S: list[ca.SX]
    R: list[ca.SX]
    q: list[ca.SX]
    r: list[ca.SX]


def _symbols(N: int) -> _Symbols:
    """Inputs in the layout of :func:`build_rti_functions`, sliced per step."""
    xb = ca.SX.sym("xbar", NX * (N + 1))
    ub = ca.SX.sym("ubar", NU * N)
    par = ca.SX.sym("par", 5 + 6 * (N + 1))
    du = ca.SX.sym("du", NU * (N - 1))
    off = 5 + 3 * (N + 1)
    return _Symbols(
        xb=xb,
        ub=ub,
        par=par,
        du=du,
        X=[xb[3 * k : 3 * k + 3] for k in range(N + 1)],
        U=[ub[2 * k : 2 * k + 2] for k in range(N)],
        x_msr=par[0:3],
        u_msr=par[3:5],
        XR=[par[5 + 3 * k : 5 + 3 * k + 3] for k in range(N + 1)],
        XDR=[par[off + 3 * k : off + 3 * k + 3] for k in range(N + 1)],
    )


def _step_linearisation(p: NmpcParams) -> ca.Function:
    """(x, θ̇) → (RK4 step F, ∂F/∂x, ∂F/∂θ̇, model rate f, ∂f/∂x, ∂f/∂θ̇)."""
    kin = p.kinematics
    xs, us = ca.SX.sym("xs", NX), ca.SX.sym("us", NU)
    Fk = kin.rk4_casadi(xs, us, p.dt_ocp)
    fk = kin.rate_casadi(xs, us)
    outs = [Fk, ca.jacobian(Fk, xs), ca.jacobian(Fk, us), fk, ca.jacobian(fk, xs)]
    return ca.Function("lin", [xs, us], [*outs, ca.jacobian(fk, us)])


def _linearise(p: NmpcParams, s: _Symbols) -> _Linearisation:
    """Linearised dynamics and the stage cost ½(‖e_x‖²_Qx + ‖e_ẋ‖²_Qẋ + ‖θ̇‖²_R) blocks."""
    N = p.n_steps
    lin = _step_linearisation(p)
    qx, qxn = ca.diag(ca.DM(p.q_x)), ca.diag(ca.DM(p.q_xn))
    qd, rr = ca.diag(ca.DM(p.q_xdot)), ca.diag(ca.DM(p.r))
    A, B, d = [], [], []
    Qk: list[ca.SX] = [None] * (N + 1)
    Sk: list[ca.SX] = [None] * N
    Rk: list[ca.SX] = [None] * N
    qk: list[ca.SX] = [None] * (N + 1)
    rk: list[ca.SX] = [None] * N
    for k in range(N):
        Fv, Ax, Bu, fv, fx, fu = lin(s.X[k], s.U[k])
        A.append(Ax)
        B.append(Bu)
        d.append(Fv - s.X[k + 1])
        if k >= 1:
            ex = s.X[k] - s.XR[k]
            ed = fv - s.XDR[k]
            Qk[k] = qx + fx.T @ qd @ fx
            Sk[k] = fx.T @ qd @ fu
            Rk[k] = rr + fu.T @ qd @ fu
            qk[k] = qx @ ex + fx.T @ qd @ ed
            rk[k] = rr @ s.U[k] + fu.T @ qd @ ed
    Qk[N] = 2 * qxn
    qk[N] = 2 * qxn @ (s.X[N] - s.XR[N])
    return _Linearisation(A, B, d, Qk, Sk, Rk, qk, rk)


def _condense(N: int, s: _Symbols, ln: _Linearisation, du0: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Hessian H and gradient g of the QP in du = (Δθ̇_1 … Δθ̇_{N−1}), states eliminated
    through the linearised dynamics in O(N²)."""
    A, B = ln.A, ln.B
    # Affine part of the state deviations: c_0 = x_msr − x̄_0, Δθ̇_0 = θ̇_msr − θ̄_0 fixed.
    c = [s.x_msr - s.X[0]]
    c.append(A[0] @ c[0] + B[0] @ du0 + ln.d[0])
    for k in range(1, N):
        c.append(A[k] @ c[k] + ln.d[k])
    # Backward recursions: P̃_k = Q_k + A_kᵀ P̃_{k+1} A_k, λ_k = Q_k c_k + q_k + A_kᵀ λ_{k+1}.
    P: list[ca.SX] = [None] * (N + 2)
    lam: list[ca.SX] = [None] * (N + 2)
    P[N] = ln.Q[N]
    lam[N] = ln.Q[N] @ c[N] + ln.q[N]
    for k in range(N - 1, 0, -1):
        P[k] = ln.Q[k] + A[k].T @ P[k + 1] @ A[k]
        lam[k] = ln.Q[k] @ c[k] + ln.q[k] + A[k].T @ lam[k + 1]
    # Forward sensitivities G_{k,i} = ∂Δx_k/∂Δθ̇_i (k > i ≥ 1).
    nz = NU * (N - 1)
    H = ca.SX.zeros(nz, nz)
    g = ca.SX.zeros(nz)
    G: dict[tuple[int, int], ca.SX] = {}
    for i in range(1, N):
        G[(i + 1, i)] = B[i]
        for k in range(i + 1, N):
            G[(k + 1, i)] = A[k] @ G[(k, i)]
    for j in range(1, N):
        T = A[j].T @ P[j + 1] @ B[j] + ln.S[j]
        sj = slice(2 * (j - 1), 2 * j)
        H[sj, sj] = B[j].T @ P[j + 1] @ B[j] + ln.R[j]
        for i in range(1, j):
            Hij = G[(j, i)].T @ T
            si = slice(2 * (i - 1), 2 * i)
            H[si, sj] = Hij
            H[sj, si] = Hij.T
        g[sj] = B[j].T @ lam[j + 1] + ln.S[j].T @ c[j] + ln.r[j]
    return H, g


def _bounds(p: NmpcParams, s: _Symbols) -> tuple[ca.SX, ca.SX]:
    """(upper, lower) bounds in daqp's layout: θ̇_k = θ̄_k + Δθ̇_k in the box as simple
    bounds (the rate row k = 0 folded into Δθ̇_1's), then the rate rows."""
    N, U = p.n_steps, s.U
    drate = p.theta_ddot_max * p.dt_ocp
    lo = ca.vertcat(*[p.theta_dot_min - U[k] for k in range(1, N)])
    hi = ca.vertcat(*[p.theta_dot_max - U[k] for k in range(1, N)])
    lo[0:2] = ca.fmax(lo[0:2], s.u_msr - drate - U[1])
    hi[0:2] = ca.fmin(hi[0:2], s.u_msr + drate - U[1])
    rate_lo = ca.vertcat(*[-drate - (U[k + 1] - U[k]) for k in range(1, N - 1)])
    rate_hi = ca.vertcat(*[drate - (U[k + 1] - U[k]) for k in range(1, N - 1)])
    return ca.vertcat(hi, rate_hi), ca.vertcat(lo, rate_lo)


def _primal_step(N: int, s: _Symbols, ln: _Linearisation, du0: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The full primal step (x̄ + Δx, θ̄ + Δθ̇) along the linearised dynamics."""
    dx = [s.x_msr - s.X[0]]
    dus = [du0] + [s.du[2 * (k - 1) : 2 * k] for k in range(1, N)]
    for k in range(N):
        dx.append(ln.A[k] @ dx[k] + ln.B[k] @ dus[k] + ln.d[k])
    xnew = ca.vertcat(*[s.X[k] + dx[k] for k in range(N + 1)])
    unew = ca.vertcat(*[s.U[k] + dus[k] for k in range(N)])
    return xnew, unew


def build_rti_functions(p: NmpcParams) -> tuple[ca.Function, ca.Function]:
    """CasADi functions of the RTI step.

    ``rti_qp(xbar, ubar, par) -> (H, g, bu, bl)``: the Gauss–Newton QP in the free control
    increments du = (Δθ̇_1 … Δθ̇_{N−1}) condensed in O(N²) (states eliminated through the
    linearised multiple-shooting dynamics, with the defects of the warm start), with simple
    bounds followed by the rate rows in ``bu``/``bl`` (daqp's layout).
    ``rti_update(xbar, ubar, par, du) -> (xnew, unew)``: the full RTI primal step.

    Layout: xbar (3(N+1)) = x_0..x_N, ubar (2N) = θ̇_0..θ̇_{N−1}, par = (x_msr 3, θ̇_msr 2,
    xʳ 3(N+1), ẋʳ 3(N+1)), all stacked per step.
    """
    N = p.n_steps
    s = _symbols(N)
    ln = _linearise(p, s)
    du0 = s.u_msr - s.U[0]
    H, g = _condense(N, s, ln, du0)
    bu, bl = _bounds(p, s)
    qp = ca.Function(
        "rti_qp",
        [s.xb, s.ub, s.par],
        [ca.densify(H), ca.densify(g), bu, bl],
        ["xbar", "ubar", "par"],
        ["H", "g", "bu", "bl"],
    )
    xnew, unew = _primal_step(N, s, ln, du0)
    upd = ca.Function(
        "rti_update",
        [s.xb, s.ub, s.par, s.du],
        [xnew, unew],
        ["xbar", "ubar", "par", "du"],
        ["xnew", "unew"],
    )
    return qp, upd
