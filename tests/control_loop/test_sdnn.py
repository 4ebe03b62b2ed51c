"""SDNN: Jacobian/gradient vs finite differences, LM and SCG on known functions, data
pipeline (de-spiking, lag alignment, split/scaling), save/load, the shipped model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from control_loop.actuator import DrivePair
from control_loop.mlp import MLP
from control_loop.mlp_training import LmSettings, ScgSettings, blas_threads, train_lm, train_scg
from control_loop.sdnn import SDNN, default_sdnn, train_sdnn
from control_loop.sdnn_data import (
    MinMaxScaler,
    collect_ramp_data,
    estimate_lag,
    hampel,
    split_and_scale,
)
from vslam.errors import ControlError, FormatError, InputFileError


def test_jacobian_and_gradient_match_finite_differences() -> None:
    mlp = MLP((1, 5, 4, 1), seed=3)
    x = np.linspace(-1, 1, 7)
    t = np.sin(2 * x)
    y, J = mlp.jacobian(x)
    np.testing.assert_allclose(y, mlp.forward(x))
    h = 1e-6
    fd = np.empty_like(J)
    for j in range(mlp.n_params):
        dw = np.zeros(mlp.n_params)
        dw[j] = h
        fd[:, j] = (mlp.forward(x, mlp.w + dw) - mlp.forward(x, mlp.w - dw)) / (2 * h)
    np.testing.assert_allclose(J, fd, atol=1e-7)
    mse, g = mlp.gradient(x, t)
    np.testing.assert_allclose(g, 2 / x.size * J.T @ (y - t), atol=1e-12)
    assert mse == pytest.approx(np.mean((y - t) ** 2))
    assert MLP().n_params == 70 + 720 + 252 + 130 + 88 + 9  # the paper's N_w formula


def test_lm_fits_known_function_and_every_accepted_step_decreases() -> None:
    x = np.linspace(-1, 1, 400)
    t = 0.8 * np.sin(3 * x) * np.exp(-x)  # within [-1, 1]
    mlp = MLP((1, 10, 10, 1), seed=0)
    res = train_lm(
        mlp,
        x,
        t,
        settings=LmSettings(goal=1e-8, min_grad=1e-12, epochs=300, chunk=128, jac_dtype="float64"),
    )
    assert mlp.mse(x, t) < 1e-6
    acc = np.array(res.accepted_losses)
    assert acc.size > 5 and np.all(np.diff(acc) < 0)
    assert res.train_mse[-1] == pytest.approx(mlp.mse(x, t))


def test_lm_stops_at_goal_and_on_validation() -> None:
    x = np.linspace(-1, 1, 300)
    t = np.tanh(2 * x)
    res = train_lm(MLP((1, 6, 1), seed=1), x, t, settings=LmSettings(goal=1e-3))
    assert res.stop_reason == "goal" and res.train_mse[-1] <= 1e-3
    rng = np.random.default_rng(0)
    tn = t + 0.3 * rng.standard_normal(x.size)  # pure noise to overfit on
    xv = rng.uniform(-1, 1, 300)
    tv = np.tanh(2 * xv) + 0.3 * rng.standard_normal(300)
    res = train_lm(
        MLP((1, 30, 30, 1), seed=1),
        x,
        tn,
        xv,
        tv,
        settings=LmSettings(goal=0.0, min_grad=0.0, epochs=200, max_fail=6),
    )
    assert res.stop_reason == "validation"
    assert len(res.val_mse) - 1 - int(np.argmin(res.val_mse)) == 6


def test_scg_converges() -> None:
    x = np.linspace(-1, 1, 400)
    t = 0.8 * np.sin(3 * x) * np.exp(-x)
    mlp = MLP((1, 10, 10, 1), seed=0)
    start = mlp.mse(x, t)
    res = train_scg(mlp, x, t, settings=ScgSettings(goal=1e-4, epochs=2000, min_grad=1e-9))
    assert res.stop_reason == "goal"
    assert mlp.mse(x, t) <= 1e-4 < start


def test_hampel_and_lag_alignment() -> None:
    rng = np.random.default_rng(1)
    x = np.sin(np.linspace(0, 20, 20_000)) + 0.001 * rng.standard_normal(20_000)
    y = x.copy()
    idx = rng.choice(20_000, 30, replace=False)
    y[idx] += 0.5
    clean, n = hampel(y)
    assert n >= 30
    assert np.abs(clean - x).max() < 0.01
    cmd = np.cumsum(rng.standard_normal(5000))
    resp = np.concatenate([np.zeros(37), cmd[:-37]])
    assert estimate_lag(cmd, resp, max_lag=200) == 37


def test_collected_data_and_split() -> None:
    data = collect_ramp_data(DrivePair(seed=0), 20_000, seed=0, ramp_time_s=3.0)
    assert data.v.size == data.rpm.size and data.v.size > 19_000
    assert data.lag_samples >= 20  # at least the 20 ms sensor delay
    assert data.rpm.max() == pytest.approx(3000, rel=0.03)
    assert data.rpm.min() == pytest.approx(-3000, rel=0.03)
    sp = split_and_scale(data.v, data.rpm, seed=0)
    n = data.v.size
    assert abs(sp.x_train.size - 0.7 * n) <= 1 and abs(sp.x_val.size - 0.15 * n) <= 1
    assert sp.x_train.min() == -1.0 and sp.x_train.max() == 1.0
    assert sp.t_train.min() == -1.0 and sp.t_train.max() == 1.0
    s = MinMaxScaler(2.0, 6.0)
    np.testing.assert_allclose(s.inverse(s.transform([2.0, 4.0, 6.0])), [2.0, 4.0, 6.0])
    with pytest.raises(ControlError, match="n_samples"):
        collect_ramp_data(DrivePair(), 10)


def test_retrain_small_sdnn_and_roundtrip(tmp_path: Path) -> None:
    model, res, split = train_sdnn(n_samples=20_000, seed=1, ramp_time_s=5.0)
    assert res.stop_reason == "goal"
    assert model.mlp.mse(split.x_test, split.t_test) < 2e-3
    path = tmp_path / "m.npz"
    model.save(path)
    back = SDNN.load(path)
    th = np.linspace(0.0, 1.5, 11)
    np.testing.assert_allclose(back.rpm_for_wheel_speed(th), model.rpm_for_wheel_speed(th))
    assert back.meta["stop_reason"] == "goal"
    bad = tmp_path / "bad.npz"
    np.savez(bad, w=np.zeros(3))
    with pytest.raises(FormatError):
        SDNN.load(bad)
    with pytest.raises(InputFileError):
        SDNN.load(tmp_path / "missing.npz")


def test_shipped_sdnn_inverts_the_drive() -> None:
    model = default_sdnn()
    assert model.meta["stop_reason"] == "goal"
    drive = DrivePair()
    th = np.linspace(0.3, 1.6, 14)
    w = drive.steady_state_wheel_speed(model.rpm_for_wheel_speed(th)[:, None], 0.15)
    # in distribution (load 0.15). The MSE goal 1e-3 on scaled targets is an RMS error of
    # ≈ 0.032 × 1,500 rpm ≈ 47 rpm ≈ 0.032 rad/s; allow twice that anywhere
    assert np.abs(w - th[:, None]).max() < 0.065
    assert np.all(np.diff(model.rpm_for_wheel_speed(np.linspace(0.05, 1.8, 50))) > 0)
    # the fast table matches the network inside the range, the network is used outside
    v = np.random.default_rng(0).uniform(-1.5, 1.5, 5000)
    np.testing.assert_allclose(model.rpm_for_speed(v), model.network_rpm(v), atol=1e-3)


def test_blas_threads_limits_every_blas_pool_and_restores_it() -> None:
    from threadpoolctl import threadpool_info

    def blas() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    before = blas()
    assert before, "numpy's BLAS must be visible to threadpoolctl"
    with blas_threads(1):
        assert blas() == [1] * len(before)
    assert blas() == before
    with blas_threads(None):  # None: leave the pools alone
        assert blas() == before
