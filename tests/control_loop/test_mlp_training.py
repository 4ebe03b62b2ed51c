"""control_loop.mlp_training: Levenberg–Marquardt and scaled conjugate gradient on a known
linear map (the (1, 1) net is y = a·x + b, so the optimum is numpy's least-squares line and
the LM step is a closed-form damped normal-equations solve), every stopping rule, the
best-validation weights returned, and chunked JᵀJ accumulation. (Fitting nonlinear functions,
the goal/validation stops of LM, SCG's goal stop and blas_threads are in test_sdnn.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.mlp import MLP
from control_loop.mlp_training import LmSettings, ScgSettings, train_lm, train_scg

RNG = np.random.default_rng(0)
X = np.linspace(-1.0, 1.0, 50)
T = 0.6 * X - 0.3 + 0.05 * RNG.standard_normal(X.size)  # a noisy line: no exact fit
A = np.stack([X, np.ones_like(X)], axis=1)  # the (1, 1) net's Jacobian rows (x, 1)
W_LS = np.linalg.lstsq(A, T, rcond=None)[0]  # independent optimum (numpy.linalg)
MSE_LS = float(np.mean((A @ W_LS - T) ** 2))
W0 = np.array([0.1, 0.2])


def _linear(w: np.ndarray = W0) -> MLP:
    mlp = MLP((1, 1))
    mlp.w = w.copy()
    return mlp


def _grad(w: np.ndarray) -> np.ndarray:
    """∇MSE of the line at ``w``, by hand: (2/P)·Aᵀ(Aw − t)."""
    return 2.0 / X.size * A.T @ (A @ w - T)


def test_lm_first_two_epochs_are_the_damped_normal_equation_steps() -> None:
    """Epoch 1 solves (AᵀA + μ₀I)Δw = −Aᵀe with μ₀ = 1e-3 and epoch 2 the same with μ₀/10
    (both steps lower the loss, so μ is never raised) — computed here with numpy.linalg."""
    mlp = _linear()
    train_lm(mlp, X, T, settings=LmSettings(goal=0.0, min_grad=0.0, epochs=2, jac_dtype="float64"))
    w1 = W0 - np.linalg.solve(A.T @ A + 1e-3 * np.eye(2), A.T @ (A @ W0 - T))
    w2 = w1 - np.linalg.solve(A.T @ A + 1e-4 * np.eye(2), A.T @ (A @ w1 - T))
    np.testing.assert_allclose(mlp.w, w2, rtol=1e-12, atol=1e-14)


def test_lm_reaches_the_least_squares_line_and_stops_on_min_grad() -> None:
    """On a linear map LM converges to numpy's lstsq line; it stops on ‖∇MSE‖ < min_grad,
    reporting the hand-computed gradient norm at the returned weights."""
    mlp = _linear()
    res = train_lm(mlp, X, T, settings=LmSettings(goal=0.0, min_grad=1e-10, jac_dtype="float64"))
    assert res.method == "lm" and res.stop_reason == "min_grad"
    np.testing.assert_allclose(mlp.w, W_LS, atol=1e-10)
    np.testing.assert_array_equal(res.w, mlp.w)
    assert res.final_gradient < 1e-10
    assert res.final_gradient == pytest.approx(np.linalg.norm(_grad(mlp.w)), abs=1e-13)
    assert res.train_mse[-1] == pytest.approx(MSE_LS, rel=1e-12)
    assert res.train_mse[0] == pytest.approx(np.mean((A @ W0 - T) ** 2), rel=1e-12)
    assert len(res.train_mse) == res.epochs + 1


def test_lm_started_at_the_optimum_gives_up_at_mu_max() -> None:
    """At the least-squares optimum no damped step can lower the loss, so μ climbs past μ_max
    and LM stops there with the weights unchanged (min_grad 0 so the gradient test passes)."""
    mlp = _linear(W_LS)
    res = train_lm(mlp, X, T, settings=LmSettings(goal=0.0, min_grad=0.0, jac_dtype="float64"))
    assert res.stop_reason == "mu_max"
    np.testing.assert_array_equal(mlp.w, W_LS)
    assert res.accepted_losses == (res.train_mse[0],)


def test_lm_epoch_limit_and_history_lengths() -> None:
    """With epochs = 3 and unreachable goals LM stops on "epochs" after exactly 3 epochs;
    histories hold the initial value plus one entry per epoch, NaN validation without a set."""
    mlp = MLP((1, 4, 1), seed=2)
    t = np.sin(2.5 * X)
    res = train_lm(mlp, X, t, settings=LmSettings(goal=0.0, min_grad=0.0, epochs=3))
    assert res.stop_reason == "epochs" and res.epochs == 3
    assert len(res.train_mse) == len(res.val_mse) == 4
    assert np.all(np.isnan(res.val_mse))
    assert res.train_mse[-1] == pytest.approx(mlp.mse(X, t), rel=1e-6)


def test_lm_chunked_normal_equations_match_one_chunk() -> None:
    """JᵀJ and Jᵀe summed over chunks of 7 rows equal the one-chunk products, so the whole
    float64 LM run is the same up to rounding (amplified ~1e-8 by the near-singular JᵀJ + μI;
    a dropped or doubled chunk would change the weights at O(1))."""
    runs = []
    for chunk in (7, 10_000):
        mlp = MLP((1, 4, 3, 1), seed=1)
        s = LmSettings(goal=0.0, min_grad=0.0, epochs=5, chunk=chunk, jac_dtype="float64")
        runs.append((train_lm(mlp, X, np.sin(2.0 * X), settings=s), mlp.w.copy()))
    np.testing.assert_allclose(runs[0][1], runs[1][1], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(runs[0][0].train_mse, runs[1][0].train_mse, rtol=1e-7)


def test_lm_returns_the_best_validation_weights() -> None:
    """Validation targets are all 0, so the start w = 0 has validation MSE 0 (the global
    minimum); training towards the line only worsens it, so LM stops on "validation" after
    max_fail failures and hands back w = 0, not its last iterate."""
    mlp = _linear(np.zeros(2))
    xv = np.linspace(-1, 1, 20)
    res = train_lm(mlp, X, T, xv, np.zeros(20),
                   settings=LmSettings(goal=0.0, min_grad=0.0, max_fail=2, jac_dtype="float64"))
    assert res.stop_reason == "validation" and res.epochs == 2
    assert res.val_mse[0] == 0.0 and min(res.val_mse[1:]) > 0.0
    np.testing.assert_array_equal(mlp.w, np.zeros(2))
    np.testing.assert_array_equal(res.w, np.zeros(2))


def test_goal_reached_returns_the_trained_weights_even_if_validation_is_worse() -> None:
    """As MATLAB does, meeting the goal returns the current weights rather than the
    best-validation ones (here validation is best at the start, w = 0)."""
    mlp = _linear(np.zeros(2))
    res = train_lm(mlp, X, T, np.linspace(-1, 1, 20), np.zeros(20),
                   settings=LmSettings(goal=2 * MSE_LS, max_fail=100, jac_dtype="float64"))
    assert res.stop_reason == "goal"
    assert mlp.mse(X, T) <= 2 * MSE_LS
    assert not np.array_equal(mlp.w, np.zeros(2))


def test_scg_solves_the_quadratic_in_n_params_iterations() -> None:
    """On a linear model the MSE is quadratic, and conjugate gradients minimise a quadratic
    in n = 2 steps: after 2 epochs SCG is on numpy's lstsq line."""
    mlp = _linear()
    res = train_scg(mlp, X, T, settings=ScgSettings(goal=0.0, min_grad=0.0, epochs=2))
    assert res.method == "scg" and res.stop_reason == "epochs" and res.epochs == 2
    np.testing.assert_allclose(mlp.w, W_LS, atol=1e-6)
    assert res.train_mse[-1] == pytest.approx(MSE_LS, rel=1e-9)
    assert np.all(np.diff(res.accepted_losses) < 0)


def test_scg_stops_on_min_grad_and_reports_the_gradient_norm() -> None:
    """SCG stops once ‖∇MSE‖ < min_grad; final_gradient is the hand gradient's norm there."""
    mlp = _linear()
    res = train_scg(mlp, X, T, settings=ScgSettings(goal=0.0, min_grad=1e-10, epochs=50))
    assert res.stop_reason == "min_grad"
    np.testing.assert_allclose(mlp.w, W_LS, atol=1e-10)
    assert res.final_gradient < 1e-10
    assert res.final_gradient == pytest.approx(np.linalg.norm(_grad(mlp.w)), abs=1e-13)


def test_scg_returns_the_best_validation_weights() -> None:
    """Same set-up as for LM: validation is minimal (0) at the start w = 0, so SCG stops
    on "validation" and returns w = 0."""
    mlp = _linear(np.zeros(2))
    res = train_scg(mlp, X, T, np.linspace(-1, 1, 20), np.zeros(20),
                    settings=ScgSettings(goal=0.0, min_grad=0.0, max_fail=3, epochs=50))
    assert res.stop_reason == "validation"
    assert res.val_mse[0] == 0.0
    assert len(res.val_mse) - 1 - int(np.argmin(res.val_mse)) == 3
    np.testing.assert_array_equal(mlp.w, np.zeros(2))


def test_training_accepts_lists_and_column_vectors() -> None:
    """Inputs are flattened: a (P, 1) column and a plain list train exactly like 1-D arrays."""
    s = LmSettings(goal=0.0, min_grad=0.0, epochs=2, jac_dtype="float64")
    a, b = _linear(), _linear()
    train_lm(a, X, T, settings=s)
    train_lm(b, X[:, None], T.tolist(), settings=s)
    np.testing.assert_array_equal(a.w, b.w)
