"""SDNN: the learned inverse model of the black-box drive (wheel speed → PMSM rpm), and the
pipeline that makes it: ramp data (:mod:`control_loop.sdnn_data`), the MLP
(:mod:`control_loop.mlp`) trained by Levenberg–Marquardt or scaled conjugate gradient
(:mod:`control_loop.mlp_training`). ``default_sdnn`` loads the shipped weights.

The names of those modules that users import from here (``MLP``, ``train_lm``,
``train_scg``, ``collect_ramp_data`` as ``control_loop`` exports them, and the settings and
split the benchmarks use) are re-exported."""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from control_loop.actuator import DrivePair, DriveParams
from control_loop.mlp import DEFAULT_LAYERS, MLP
from control_loop.mlp_training import LmSettings, ScgSettings, TrainResult, train_lm, train_scg
from control_loop.plant import FloatArray
from control_loop.robot import RobotParams
from control_loop.sdnn_data import DataSplit, MinMaxScaler, collect_ramp_data, split_and_scale
from vslam.errors import FormatError, InputFileError

__all__ = [
    "DEFAULT_WEIGHTS",
    "MLP",
    "SDNN",
    "LmSettings",
    "ScgSettings",
    "collect_ramp_data",
    "default_sdnn",
    "split_and_scale",
    "train_lm",
    "train_scg",
    "train_sdnn",
]

log = logging.getLogger(__name__)

DEFAULT_WEIGHTS = Path(__file__).parent / "data" / "sdnn_default.npz"


class SDNN:
    """The trained inverse drive model: wheel speed θ̇ (rad/s) → v = r·θ̇ → scaled → MLP →
    unscaled PMSM rpm. Holds the scalers fitted on the training split. Because the input is
    scalar, inputs inside the training range are evaluated from a dense table of the network
    (``TABLE_POINTS`` samples, linear interpolation; error < 1e-3 rpm, tested) — ~10× faster
    at the 1 kHz rate; inputs outside it go through the network itself."""

    TABLE_POINTS = 20001

    def __init__(
        self,
        mlp: MLP,
        x_scaler: MinMaxScaler,
        t_scaler: MinMaxScaler,
        wheel_radius: float,
        meta: dict[str, object] | None = None,
    ) -> None:
        self.mlp = mlp
        self.x_scaler = x_scaler
        self.t_scaler = t_scaler
        self.wheel_radius = float(wheel_radius)
        self.meta: dict[str, object] = dict(meta or {})
        params = mlp.layer_params(mlp.w)
        self._params = [(W.copy(), b.copy()) for W, b in params]
        self._xa = 2.0 / (x_scaler.hi - x_scaler.lo)
        self._xb = -1.0 - x_scaler.lo * self._xa
        self._ta = 0.5 * (t_scaler.hi - t_scaler.lo)
        self._tb = t_scaler.lo + self._ta
        self._tab_v = np.linspace(x_scaler.lo, x_scaler.hi, self.TABLE_POINTS)
        self._tab_rpm = self.network_rpm(self._tab_v)

    def network_rpm(self, v: ArrayLike) -> FloatArray:
        """PMSM rpm for rim speed ``v`` (m/s) straight from the network (no table)."""
        v = np.asarray(v, dtype=np.float64)
        a = (v.reshape(-1, 1) * self._xa) + self._xb
        for W, b in self._params[:-1]:
            a = np.tanh(a @ W.T + b)
        W, b = self._params[-1]
        return ((a @ W.T + b) * self._ta + self._tb).reshape(v.shape)

    def rpm_for_speed(self, v: ArrayLike) -> FloatArray:
        """PMSM rpm for rim speed ``v`` (m/s), any shape."""
        v = np.asarray(v, dtype=np.float64)
        out = np.interp(v, self._tab_v, self._tab_rpm)
        outside = (v < self._tab_v[0]) | (v > self._tab_v[-1])
        if np.any(outside):
            out = np.where(outside, self.network_rpm(v), out)
        return out

    def rpm_for_wheel_speed(self, theta_dot: ArrayLike) -> FloatArray:
        """PMSM rpm for wheel speed ``theta_dot`` (rad/s), any shape (input v = r·θ̇)."""
        return self.rpm_for_speed(self.wheel_radius * np.asarray(theta_dot, dtype=np.float64))

    def save(self, path: Path | str) -> None:
        """Write weights, layer sizes, scalers, wheel radius and metadata to ``.npz``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            path,
            w=self.mlp.w,
            layers=np.array(self.mlp.layers),
            x_scale=np.array([self.x_scaler.lo, self.x_scaler.hi]),
            t_scale=np.array([self.t_scaler.lo, self.t_scaler.hi]),
            wheel_radius=np.array(self.wheel_radius),
            meta=np.array(json.dumps(self.meta)),
        )

    @staticmethod
    def load(path: Path | str) -> SDNN:
        """Read an ``.npz`` written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise InputFileError(f"{path}: SDNN weights file not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                layers = tuple(int(n) for n in z["layers"])
                w = np.array(z["w"], dtype=np.float64)
                xs, ts = z["x_scale"], z["t_scale"]
                radius = float(z["wheel_radius"])
                meta = json.loads(str(z["meta"]))
        except (KeyError, ValueError, OSError) as err:
            raise FormatError(f"{path}: not an SDNN weights file ({err})") from err
        mlp = MLP(layers)
        if w.shape != (mlp.n_params,):
            raise FormatError(
                f"{path}: w has {w.shape} entries, layers {layers} need {mlp.n_params}"
            )
        mlp.w = w
        return SDNN(
            mlp,
            MinMaxScaler(float(xs[0]), float(xs[1])),
            MinMaxScaler(float(ts[0]), float(ts[1])),
            radius,
            meta,
        )


def _fingerprint(drive_params: DriveParams, robot_params: RobotParams) -> str:
    """What the shipped weights were trained for: the drive's parameters and the radius."""
    return json.dumps(
        {"drive": asdict(drive_params), "radius": robot_params.wheel_radius}, sort_keys=True
    )


def train_sdnn(
    drive_params: DriveParams | None = None,
    robot_params: RobotParams | None = None,
    n_samples: int = 200_000,
    seed: int = 0,
    layers: Sequence[int] = DEFAULT_LAYERS,
    settings: LmSettings | None = None,
    ramp_time_s: float = 10.0,
) -> tuple[SDNN, TrainResult, DataSplit]:
    """The whole pipeline: collect ramp data from a fresh drive, split/scale, train by LM.
    Returns (SDNN, training result, the split used)."""
    dp = drive_params if drive_params is not None else DriveParams()
    rp = robot_params if robot_params is not None else RobotParams()
    data = collect_ramp_data(
        DrivePair(dp, seed=seed), n_samples, seed=seed, robot_params=rp, ramp_time_s=ramp_time_s
    )
    split = split_and_scale(data.v, data.rpm, seed=seed)
    mlp = MLP(layers, seed=seed)
    res = train_lm(mlp, split.x_train, split.t_train, split.x_val, split.t_val, settings)
    meta: dict[str, object] = {
        "fingerprint": _fingerprint(dp, rp),
        "n_samples": int(data.v.size),
        "lag_samples": data.lag_samples,
        "spikes_removed": data.spikes_removed,
        "method": res.method,
        "epochs": res.epochs,
        "stop_reason": res.stop_reason,
        "train_mse": res.train_mse[-1],
        "test_mse": mlp.mse(split.x_test, split.t_test),
        "seed": seed,
    }
    return SDNN(mlp, split.x_scaler, split.t_scaler, rp.wheel_radius, meta), res, split


@functools.lru_cache(maxsize=8)
def default_sdnn(
    drive_params: DriveParams = DriveParams(),  # noqa: B008 - frozen, hashable
    robot_params: RobotParams = RobotParams(),  # noqa: B008
) -> SDNN:
    """The shipped SDNN (trained once on the default drive and robot). For other
    parameters a fresh one is trained (50,000 samples, LM; cached per process)."""
    if DEFAULT_WEIGHTS.is_file():
        model = SDNN.load(DEFAULT_WEIGHTS)
        if model.meta.get("fingerprint") == _fingerprint(drive_params, robot_params):
            return model
    log.warning("no shipped SDNN for these drive/robot parameters: training one (~10 s)")
    model, _, _ = train_sdnn(drive_params, robot_params, n_samples=50_000)
    return model
