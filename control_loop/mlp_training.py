"""Training the MLP in numpy, as MATLAB's toolbox does it: Levenberg–Marquardt (``trainlm``;
JᵀJ and Jᵀe accumulated over chunks so memory stays bounded) and scaled conjugate gradient
(Møller 1993, ``trainscg``), both stopping early on validation failures and returning the
best-validation weights. BLAS runs on ``blas_threads`` threads meanwhile (threadpoolctl).
All MSE figures (goal 1e-3) are on the *scaled* targets, as MATLAB reports them when the
scaling is done outside the network."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike
from threadpoolctl import threadpool_limits

from control_loop.mlp import MLP
from control_loop.plant import FloatArray

__all__ = [
    "LmSettings",
    "ScgSettings",
    "TrainResult",
    "blas_threads",
    "train_lm",
    "train_scg",
]


@contextlib.contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Temporarily limit every loaded BLAS (numpy's and scipy's OpenBLAS) to ``n`` threads
    (a no-op when ``n`` is None). Small Jacobians run far faster on one thread, and
    OpenBLAS's spinning threads collapse on a busy shared machine."""
    if n is None:
        yield
        return
    with threadpool_limits(limits=max(1, int(n)), user_api="blas"):
        yield


@dataclass(frozen=True)
class LmSettings:
    """Levenberg–Marquardt (MATLAB ``trainlm`` defaults): μ₀ 1e-3, ÷10 on success, ×10 on
    failure up to μ_max; stop at MSE ``goal`` (scaled targets), ‖∇MSE‖ < ``min_grad``,
    ``epochs`` or ``max_fail`` consecutive validation failures. J chunks of ``chunk`` rows,
    products in ``jac_dtype`` (float32 halves the JᵀJ time; sums accumulate in float64)."""

    goal: float = 1e-3
    min_grad: float = 1e-4
    epochs: int = 200
    max_fail: int = 6
    mu0: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    chunk: int = 8192
    jac_dtype: str = "float32"
    blas_threads: int | None = 1


@dataclass(frozen=True)
class ScgSettings:
    """Scaled conjugate gradient (Møller 1993 / MATLAB ``trainscg``): σ = 5e-5, λ = 5e-7;
    same stopping rules as :class:`LmSettings`."""

    goal: float = 1e-3
    min_grad: float = 1e-4
    epochs: int = 200
    max_fail: int = 6
    sigma: float = 5e-5
    lambda0: float = 5e-7
    blas_threads: int | None = 1


@dataclass(frozen=True)
class TrainResult:
    """What a training run did: per-epoch training/validation MSE (scaled targets), the
    accepted-step training losses, why it stopped, wall time; ``w`` the returned weights
    (the best-validation ones, as MATLAB returns)."""

    method: str
    epochs: int
    train_mse: tuple[float, ...]
    val_mse: tuple[float, ...]
    stop_reason: str
    seconds: float
    w: FloatArray = field(repr=False)
    accepted_losses: tuple[float, ...] = ()
    final_gradient: float = float("nan")


class _Validation:
    """Early stopping on a validation set: the best validation MSE, its weights and the
    number of consecutive failures to improve on it."""

    def __init__(self, mlp: MLP, x_val: FloatArray | None, t_val: FloatArray | None,
                 w: FloatArray) -> None:
        self.mlp = mlp
        self.x, self.t = x_val, t_val
        self.best = np.inf
        self.best_w = w.copy()
        self.fails = 0

    def check(self, w: FloatArray) -> float:
        """Validation MSE of ``w`` (NaN without a validation set); tracks the best."""
        if self.x is None or self.t is None or self.x.size == 0:
            return float("nan")
        v = self.mlp.mse(self.x, self.t, w)
        if v < self.best:
            self.best, self.best_w, self.fails = v, w.copy(), 0
        else:
            self.fails += 1
        return v


@dataclass
class _History:
    """What a training loop records: per-epoch training/validation MSE, accepted losses."""

    train: list[float]
    val: list[float]
    accepted: list[float]


def _vectors(
    x: ArrayLike, t: ArrayLike, x_val: ArrayLike | None, t_val: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
    """Inputs and targets (training, optional validation) as flat float64 vectors."""
    def flat(a: ArrayLike | None) -> FloatArray | None:
        return None if a is None else np.asarray(a, dtype=np.float64).ravel()

    xv, tv = flat(x_val), flat(t_val)
    return flat(x), flat(t), xv, tv  # type: ignore[return-value]


def _finish(
    method: str, mlp: MLP, w: FloatArray, val: _Validation, reason: str, epoch: int,
    hist: _History, t0: float, grad_norm: float,
) -> TrainResult:
    """Store the returned weights in ``mlp`` (the best-validation ones unless the goal was
    met or there is no validation set, as MATLAB returns) and summarise the run."""
    best_w = w if val.x is None or reason == "goal" else val.best_w
    mlp.w = np.asarray(best_w).copy()
    return TrainResult(
        method,
        epoch,
        tuple(hist.train),
        tuple(hist.val),
        reason,
        time.perf_counter() - t0,
        mlp.w.copy(),
        tuple(hist.accepted),
        grad_norm,
    )


def train_lm(
    mlp: MLP,
    x: ArrayLike,
    t: ArrayLike,
    x_val: ArrayLike | None = None,
    t_val: ArrayLike | None = None,
    settings: LmSettings | None = None,
) -> TrainResult:
    """Train ``mlp`` in place by Levenberg–Marquardt on scaled data. Per epoch J is built in
    chunks and reduced to JᵀJ and Jᵀe; then (JᵀJ + μI)Δw = −Jᵀe is solved (Cholesky) with μ
    raised ×10 until the loss drops (accept, μ ÷10) or μ exceeds μ_max."""
    s = settings if settings is not None else LmSettings()
    with blas_threads(s.blas_threads):
        return _train_lm(mlp, *_vectors(x, t, x_val, t_val), s)


def _normal_equations(
    mlp: MLP, x: FloatArray, e: FloatArray, w: FloatArray, buf: np.ndarray, chunk: int
) -> tuple[FloatArray, FloatArray]:
    """JᵀJ and Jᵀe over chunks of ``chunk`` samples (J in ``buf``'s dtype, sums in float64)."""
    n = mlp.n_params
    dtype = buf.dtype
    JtJ = np.zeros((n, n))
    Jte = np.zeros(n)
    for lo in range(0, x.size, chunk):
        hi = min(lo + chunk, x.size)
        _, Jc = mlp.jacobian(x[lo:hi], w, out=buf)
        JtJ += Jc.T @ Jc
        Jte += (e[lo:hi].astype(dtype) @ Jc).astype(np.float64)
    return JtJ, Jte


def _lm_step(
    mlp: MLP, x: FloatArray, t: FloatArray, w: FloatArray, loss: float, JtJ: FloatArray,
    Jte: FloatArray, mu: float, s: LmSettings,
) -> tuple[FloatArray, FloatArray, float, float] | None:
    """Raise μ from ``mu`` until a damped step lowers the loss: (w, e, loss, next μ), or
    None when μ exceeds μ_max first."""
    eye = np.eye(mlp.n_params)
    while mu <= s.mu_max:
        try:
            cf = scipy.linalg.cho_factor(JtJ + mu * eye, check_finite=False)
            dw = -scipy.linalg.cho_solve(cf, Jte, check_finite=False)
        except np.linalg.LinAlgError:
            mu *= s.mu_inc
            continue
        w_c = w + dw
        e_c = mlp.forward(x, w_c) - t
        loss_c = float(np.mean(e_c**2))
        if np.isfinite(loss_c) and loss_c < loss:
            return w_c, e_c, loss_c, mu * s.mu_dec
        mu *= s.mu_inc
    return None


def _train_lm(
    mlp: MLP,
    x: FloatArray,
    t: FloatArray,
    xv: FloatArray | None,
    tv: FloatArray | None,
    s: LmSettings,
) -> TrainResult:
    """The Levenberg–Marquardt loop of :func:`train_lm` on flat vectors."""
    P = x.size
    buf = np.empty((min(s.chunk, P), mlp.n_params), dtype=np.dtype(s.jac_dtype))
    t0 = time.perf_counter()
    w = mlp.w.copy()
    mu = s.mu0
    e = mlp.forward(x, w) - t
    loss = float(np.mean(e**2))
    val = _Validation(mlp, xv, tv, w)
    hist = _History([loss], [val.check(w)], [loss])
    reason, grad_norm, epoch = "epochs", float("nan"), 0
    for epoch in range(1, s.epochs + 1):
        if loss <= s.goal:
            reason, epoch = "goal", epoch - 1
            break
        JtJ, Jte = _normal_equations(mlp, x, e, w, buf, s.chunk)
        grad_norm = float(np.linalg.norm(2.0 / P * Jte))
        if grad_norm < s.min_grad:
            reason, epoch = "min_grad", epoch - 1
            break
        step = _lm_step(mlp, x, t, w, loss, JtJ, Jte, mu, s)
        if step is not None:
            w, e, loss, mu = step
            hist.accepted.append(loss)
        hist.train.append(loss)
        hist.val.append(val.check(w))
        if step is None:
            reason = "mu_max"
            break
        if val.fails >= s.max_fail:
            reason = "validation"
            break
        if loss <= s.goal:
            reason = "goal"
            break
    return _finish("lm", mlp, w, val, reason, epoch, hist, t0, grad_norm)


def train_scg(
    mlp: MLP,
    x: ArrayLike,
    t: ArrayLike,
    x_val: ArrayLike | None = None,
    t_val: ArrayLike | None = None,
    settings: ScgSettings | None = None,
) -> TrainResult:
    """Train ``mlp`` in place by scaled conjugate gradient (Møller 1993), one epoch per
    iteration as MATLAB ``trainscg`` counts them; full-batch gradients by backprop."""
    s = settings if settings is not None else ScgSettings()
    with blas_threads(s.blas_threads):
        return _train_scg(mlp, *_vectors(x, t, x_val, t_val), s)


@dataclass
class _ScgState:
    """Møller's iterate: weights, loss, gradient, residual r = −g, direction p, the scale
    λ and λ̄, whether the last step succeeded, and the curvature estimate δ."""

    w: FloatArray
    E: float
    g: FloatArray
    r: FloatArray
    p: FloatArray
    lam: float
    lam_bar: float = 0.0
    success: bool = True
    delta: float = 0.0


def _scg_iteration(mlp: MLP, x: FloatArray, t: FloatArray, st: _ScgState, epoch: int,
                   sigma: float) -> bool:
    """One SCG iteration in place on ``st`` (Møller 1993, steps 2–9); True if accepted."""
    p = st.p
    p2 = float(p @ p)
    if st.success:
        sig = sigma / np.sqrt(p2)
        _, g_s = mlp.gradient(x, t, st.w + sig * p)
        st.delta = float(p @ (g_s - st.g)) / sig
    st.delta += (st.lam - st.lam_bar) * p2
    if st.delta <= 0:
        st.lam_bar = 2.0 * (st.lam - st.delta / p2)
        st.delta = -st.delta + st.lam * p2
        st.lam = st.lam_bar
    mu_k = float(p @ st.r)
    alpha = mu_k / st.delta
    w_new = st.w + alpha * p
    E_new, g_new = mlp.gradient(x, t, w_new)
    Delta = 2.0 * st.delta * (st.E - E_new) / mu_k**2 if mu_k != 0 else -1.0
    accepted = bool(Delta >= 0 and np.isfinite(E_new))
    if accepted:
        st.w, st.E, st.g = w_new, E_new, g_new
        r_new = -g_new
        st.lam_bar, st.success = 0.0, True
        if epoch % mlp.n_params == 0:
            st.p = r_new.copy()
        else:
            beta = (float(r_new @ r_new) - float(r_new @ st.r)) / mu_k
            st.p = r_new + beta * p
        st.r = r_new
        if Delta >= 0.75:
            st.lam *= 0.25
    else:
        st.lam_bar, st.success = st.lam, False
    if Delta < 0.25:
        st.lam += st.delta * (1.0 - Delta) / p2
    st.lam = min(st.lam, 1e100)
    return accepted


def _train_scg(
    mlp: MLP,
    x: FloatArray,
    t: FloatArray,
    xv: FloatArray | None,
    tv: FloatArray | None,
    s: ScgSettings,
) -> TrainResult:
    """The scaled-conjugate-gradient loop of :func:`train_scg` on flat vectors."""
    t0 = time.perf_counter()
    w = mlp.w.copy()
    E, g = mlp.gradient(x, t, w)
    st = _ScgState(w=w, E=E, g=g, r=-g, p=(-g).copy(), lam=s.lambda0)
    val = _Validation(mlp, xv, tv, w)
    hist = _History([E], [val.check(w)], [E])
    reason, epoch = "epochs", 0
    for epoch in range(1, s.epochs + 1):
        if s.goal >= st.E:
            reason, epoch = "goal", epoch - 1
            break
        if np.linalg.norm(st.g) < s.min_grad:
            reason, epoch = "min_grad", epoch - 1
            break
        if _scg_iteration(mlp, x, t, st, epoch, s.sigma):
            hist.accepted.append(st.E)
        hist.train.append(st.E)
        hist.val.append(val.check(st.w))
        if val.fails >= s.max_fail:
            reason = "validation"
            break
        if s.goal >= st.E:
            reason = "goal"
            break
    return _finish("scg", mlp, st.w, val, reason, epoch, hist, t0, float(np.linalg.norm(st.g)))
