"""Multiple-shooting NMPC of the paper's Section IV on ẋ = Ad_G·J·θ̇, built with CasADi, with
two solvers behind one interface: IPOPT (fully converged reference) and a real-time iteration
(one Gauss–Newton SQP step per call from a shifted warm start, compiled C + a dense QP).

Problem (decision vector z = [x_0, θ̇_0, …, x_{N−1}, θ̇_{N−1}, x_N] ∈ R^{5N+3}):

    min  ½ Σ_{k=1}^{N−1} (‖x_k − x_kʳ‖²_Qx + ‖f(x_k, θ̇_k) − ẋ_kʳ‖²_Qẋ + ‖θ̇_k‖²_R)
         + ‖x_N − x_Nʳ‖²_QxN
    s.t. x_0 = x_msr, θ̇_0 = θ̇_msr, x_{k+1} = RK4(x_k, θ̇_k, Δt),
         θ̇_min ≤ θ̇_k ≤ θ̇_max (k = 1…N−1),
         |θ̇_{k+1} − θ̇_k| ≤ θ̈_max·Δt (k = 0…N−2).

Readings of the paper that are ours (documented, not the paper's words): the θ̈ bound is per
second (rad/s²), applied to finite differences over the OCP step Δt; the terminal ẋ term is
omitted because z holds no θ̇_N to evaluate it; θ̇_msr is clipped into [θ̇_min, θ̇_max] before
it becomes θ̇_0 (otherwise a noisy reading outside the box makes the OCP infeasible). The
paper-literal variant (``initial_control="measured"``, ``command="next"``) pins θ̇_0 = θ̇_msr
and sends θ̇_1, the first free control (sending θ̇_0 would just hold the current speed). The
default pins θ̇_0 to the previous command and sends the piecewise-linear plan one NMPC period
ahead, θ̇_0 + (θ̇_1 − θ̇_0)·period/Δt, so the issued command itself obeys |θ̈| ≤ θ̈_max; see
``NmpcParams`` for why.
Q_ẋ is not given in the paper; the default diag(1, 1, 1) is ours.

The pieces: :mod:`control_loop.nmpc_ocp` (settings, solution, solver interface, objective),
:mod:`control_loop.nmpc_ipopt` (:class:`IpoptNmpc`), :mod:`control_loop.nmpc_qp` and
:mod:`control_loop.nmpc_rti` (:class:`RtiNmpc`); the model is
:class:`control_loop.kinematics.SkidSteerKinematics` on the settings' geometry. This module
keeps the names the rest of the code imports from it.
"""

from __future__ import annotations

from typing import Literal

from control_loop.nmpc_ipopt import IpoptNmpc
from control_loop.nmpc_ocp import NmpcParams, NmpcSolution, NmpcSolver, ocp_cost, unwrap_to
from control_loop.nmpc_rti import RtiNmpc
from vslam.errors import ControlError

__all__ = [
    "IpoptNmpc",
    "NmpcParams",
    "NmpcSolution",
    "NmpcSolver",
    "RtiNmpc",
    "make_solver",
    "ocp_cost",
    "unwrap_to",
]


def make_solver(kind: Literal["rti", "ipopt"], params: NmpcParams | None = None) -> NmpcSolver:
    """Build an NMPC solver by name: "rti" (real-time iteration) or "ipopt" (converged)."""
    if kind == "rti":
        return RtiNmpc(params)
    if kind == "ipopt":
        return IpoptNmpc(params)
    raise ControlError(f"NMPC solver: expected 'rti' or 'ipopt', got {kind!r}")
