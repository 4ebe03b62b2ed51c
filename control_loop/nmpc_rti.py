"""The real-time-iteration NMPC: one Gauss–Newton SQP step per call from a shifted warm start,
the QP of :mod:`control_loop.nmpc_qp` generated as C, compiled once into a cache and loaded
with ``casadi.external``, and solved dense with daqp."""

from __future__ import annotations

import hashlib
import logging
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import daqp
import numpy as np

from control_loop.nmpc_ocp import (
    NU,
    NX,
    NmpcParams,
    NmpcSolution,
    issue_command,
    next_period,
    reference_controls,
    shift_plan,
    unwrap_to,
)
from control_loop.nmpc_qp import build_rti_functions
from control_loop.plant import FloatArray
from vslam.errors import ControlError

__all__ = ["RtiNmpc"]

_LOG = logging.getLogger(__name__)


def _rate_matrix(N: int) -> FloatArray:
    """Rows Δθ̇_{k+1} − Δθ̇_k for k = 1…N−2 over du = (Δθ̇_1…Δθ̇_{N−1})."""
    nz = NU * (N - 1)
    m = NU * (N - 2)
    A = np.zeros((m, nz))
    for r in range(m):
        A[r, r] = -1.0
        A[r, r + 2] = 1.0
    return A


def _cache_root(p: NmpcParams) -> Path:
    """Where compiled RTI libraries are kept (``cache_dir``, else the user's cache)."""
    if p.cache_dir is not None:
        return Path(p.cache_dir)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vslam-workbench" / "nmpc"


def _compile_functions(p: NmpcParams, funcs: list[ca.Function]) -> list[ca.Function] | None:
    """Generate C for ``funcs``, compile once into the cache keyed by a hash of the source,
    and load it with ``casadi.external``. Returns None when no compiler is usable (auto)."""
    if p.compile == "never":
        return None
    cc = shutil.which(p.compiler)
    if cc is None:
        if p.compile == "always":
            raise ControlError(f"NmpcParams.compiler: {p.compiler!r} not found on PATH")
        _LOG.warning("no C compiler %r on PATH: RTI runs uncompiled (slower)", p.compiler)
        return None
    with tempfile.TemporaryDirectory(prefix="nmpc-gen-") as tmp:
        gen = ca.CodeGenerator("rti_nmpc.c", {"with_header": False})
        for f in funcs:
            gen.add(f)
        src_path = Path(gen.generate(tmp + os.sep))
        src = src_path.read_bytes()
        key = hashlib.sha256(src + b"|-O2 -shared -fPIC|" + ca.__version__.encode()).hexdigest()
        root = _cache_root(p) / key[:16]
        lib = root / "rti_nmpc.so"
        if not lib.exists():
            root.mkdir(parents=True, exist_ok=True)
            tmp_lib = root / f".rti_nmpc.{os.getpid()}.so"
            cmd = [cc, "-O2", "-shared", "-fPIC", "-o", str(tmp_lib), str(src_path), "-lm"]
            try:
                subprocess.run(cmd, check=True, capture_output=True, timeout=600)
            except (OSError, subprocess.SubprocessError) as err:
                tmp_lib.unlink(missing_ok=True)
                if p.compile == "always":
                    raise ControlError(f"NMPC code generation: compiling failed ({err})") from err
                _LOG.warning("compiling the RTI code failed (%s): running uncompiled", err)
                return None
            os.replace(tmp_lib, lib)
    return [ca.external(f.name(), str(lib)) for f in funcs]


@dataclass
class _Buffers:
    """Preallocated numpy buffers bound to a CasADi ``Function.buffer()``."""

    xbar: FloatArray
    ubar: FloatArray
    par: FloatArray
    du: FloatArray
    H: FloatArray
    g: FloatArray
    bu: FloatArray
    bl: FloatArray
    xnew: FloatArray
    unew: FloatArray
    keep: list[object] = field(default_factory=list)


class RtiNmpc:
    """Real-time iteration: each call shifts the previous plan by the elapsed time, builds the
    Gauss–Newton QP at it (compiled C via ``casadi.external``, called through
    ``Function.buffer()``), solves the dense condensed QP with daqp, and takes the full step.
    One SQP iteration per call; the first call after ``reset`` runs ``warmup_iterations``."""

    def __init__(self, params: NmpcParams | None = None) -> None:
        self.params = params if params is not None else NmpcParams()
        p = self.params
        N = p.n_steps
        qp, upd = build_rti_functions(p)
        compiled = _compile_functions(p, [qp, upd])
        self.compiled = compiled is not None
        if compiled is not None:
            qp, upd = compiled
        self._qp_fn, self._upd_fn = qp, upd
        nz = NU * (N - 1)
        m = NU * (N - 2)
        b = _Buffers(
            xbar=np.zeros(NX * (N + 1)),
            ubar=np.zeros(NU * N),
            par=np.zeros(5 + 6 * (N + 1)),
            du=np.zeros(nz),
            H=np.zeros(nz * nz),
            g=np.zeros(nz),
            bu=np.zeros(nz + m),
            bl=np.zeros(nz + m),
            xnew=np.zeros(NX * (N + 1)),
            unew=np.zeros(NU * N),
        )
        qb, self._qp_call = qp.buffer()
        for i, arr in enumerate((b.xbar, b.ubar, b.par)):
            qb.set_arg(i, memoryview(arr))
        for i, arr in enumerate((b.H, b.g, b.bu, b.bl)):
            qb.set_res(i, memoryview(arr))
        ubf, self._upd_call = upd.buffer()
        for i, arr in enumerate((b.xbar, b.ubar, b.par, b.du)):
            ubf.set_arg(i, memoryview(arr))
        for i, arr in enumerate((b.xnew, b.unew)):
            ubf.set_res(i, memoryview(arr))
        b.keep = [qb, ubf]
        self._b = b
        self._Hm = b.H.reshape((nz, nz))  # symmetric: C view of the column-major buffer
        self._A = _rate_matrix(N)
        self._sense = np.zeros(nz + m, dtype=np.int32)
        self._X = b.xbar.reshape(N + 1, NX)
        self._U = b.ubar.reshape(N, NU)
        self._xr_view = b.par[5 : 5 + 3 * (N + 1)].reshape(N + 1, 3)
        self._xdr_view = b.par[5 + 3 * (N + 1) :].reshape(N + 1, 3)
        self.qp_iterations = 0
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (the next call runs the warm-up iterations)."""
        self._warm = False
        self._sense[:] = 0
        self._last_cmd = np.zeros(2)

    def _iterate(self) -> str:
        """One Gauss–Newton SQP iteration at the current (xbar, ubar); updates them."""
        b = self._b
        self._qp_call()
        x, _, exitflag, info = daqp.solve(self._Hm, b.g, self._A, b.bu, b.bl, self._sense)
        if exitflag < 1 or not np.all(np.isfinite(x)):
            return f"qp-failed({exitflag})"
        self.qp_iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        b.du[:] = x
        self._upd_call()
        b.xbar[:] = b.xnew
        b.ubar[:] = b.unew
        return "ok"

    def _fallback_plan(self, u0: FloatArray, lo: float, hi: float) -> None:
        """After a failed QP keep the (shifted or cold) plan, but as the OCP would have it:
        θ̇_0 pinned to ``u0``, each later θ̇ within θ̈_max·dt of the one before, all in the box
        (without the pin a failed first QP commanded the reference speed from standstill)."""
        U = self._U
        step = self.params.theta_ddot_max * self.params.dt_ocp
        U[0] = u0
        for k in range(1, U.shape[0]):
            U[k] = np.clip(U[k], U[k - 1] - step, U[k - 1] + step)
        np.clip(U, lo, hi, out=U)

    def solve(
        self,
        x_msr: FloatArray,
        theta_dot_msr: FloatArray,
        ref_states: FloatArray,
        ref_rates: FloatArray,
        elapsed_s: float | None = None,
    ) -> NmpcSolution:
        """One real-time iteration from the measured state (see class docstring)."""
        t0 = time.perf_counter()
        p = self.params
        b = self._b
        xr = np.asarray(ref_states, dtype=np.float64)
        xdr = np.asarray(ref_rates, dtype=np.float64)
        N = p.n_steps
        if xr.shape != (N + 1, 3) or xdr.shape != (N + 1, 3):
            raise ControlError(
                f"NMPC ref_states/ref_rates: expected shape {(N + 1, 3)}, "
                f"got {xr.shape} and {xdr.shape}"
            )
        par = b.par
        a_msr = unwrap_to(float(x_msr[2]), float(xr[0, 2]))
        lo, hi = p.theta_dot_min, p.theta_dot_max
        if p.initial_control == "commanded" and self._warm:
            ur, ul = self._last_cmd[0], self._last_cmd[1]
        else:
            ur, ul = float(theta_dot_msr[0]), float(theta_dot_msr[1])
        vals = (float(x_msr[0]), float(x_msr[1]), a_msr, ur, ul)
        if not all(math.isfinite(v) for v in vals):
            raise ControlError("NMPC x_msr/theta_dot_msr: expected finite values")
        par[0], par[1], par[2] = vals[0], vals[1], a_msr
        par[3] = lo if ur < lo else (hi if ur > hi else ur)
        par[4] = lo if ul < lo else (hi if ul > hi else ul)
        self._xr_view[:] = xr
        self._xdr_view[:] = xdr
        status = "ok"
        if not self._warm:
            self._X[:] = xr
            self._X[0] = par[0:3]
            self._U[:] = reference_controls(p, xr, xdr)
            self._sense[:] = 0
            for _ in range(max(1, p.warmup_iterations)):
                status = self._iterate()
                if status != "ok":
                    break
            self._warm = status == "ok"
        else:
            frac = (p.period_s if elapsed_s is None else elapsed_s) / p.dt_ocp
            shift_plan(self._X, frac)
            shift_plan(self._U, frac)
            status = self._iterate()
        if status != "ok":
            self._fallback_plan(par[3:5], lo, hi)
        cmd = issue_command(p, self._U[0], self._U[1], next_period(p, elapsed_s))
        self._last_cmd = cmd
        ms = (time.perf_counter() - t0) * 1e3
        return NmpcSolution(cmd, self._X.copy(), self._U.copy(), ms, status)
