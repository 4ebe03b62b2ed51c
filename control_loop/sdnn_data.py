"""SDNN training data: ramp the black-box drive's rpm command 0 → ±rated under varied loads
(with command dither, sensor noise, spikes and delay), de-spike (Hampel filter), align the
lag, and split 70/15/15 with [−1, 1] min/max scaling fitted on the training split (MATLAB
``dividerand`` + ``mapminmax``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import median_filter, uniform_filter1d
from scipy.signal import lfilter

from control_loop.actuator import DrivePair
from control_loop.plant import FloatArray
from control_loop.robot import RobotParams
from vslam.errors import ControlError

__all__ = [
    "DataSplit",
    "MinMaxScaler",
    "RampData",
    "collect_ramp_data",
    "estimate_lag",
    "hampel",
    "split_and_scale",
]


@dataclass(frozen=True)
class RampData:
    """Aligned, de-spiked input/output pairs: ``v`` wheel-rim speed (m/s, the SDNN input)
    and ``rpm`` the PMSM command (the target); plus what preprocessing found."""

    v: FloatArray
    rpm: FloatArray
    lag_samples: int
    spikes_removed: int
    dt: float


def hampel(x: ArrayLike, half_window: int = 25, n_sigmas: float = 4.0) -> tuple[FloatArray, int]:
    """Hampel de-spiking: replace samples more than ``n_sigmas`` robust σ (1.4826·MAD) from
    the moving median by that median. Returns (filtered copy, number replaced)."""
    x = np.asarray(x, dtype=np.float64)
    size = 2 * half_window + 1
    med = median_filter(x, size=size, mode="nearest")
    mad = median_filter(np.abs(x - med), size=size, mode="nearest")
    # floor the scale so flat stretches (MAD = 0) do not flag quantisation-level noise
    scale = 1.4826 * np.maximum(mad, 1e-9 + 1e-6 * np.abs(med))
    bad = np.abs(x - med) > n_sigmas * scale
    out = np.where(bad, med, x)
    return out, int(bad.sum())


def estimate_lag(command: ArrayLike, response: ArrayLike, max_lag: int, smooth: int = 1) -> int:
    """Delay (samples, ≥ 0) of ``response`` behind ``command``: the shift maximising the
    cross-correlation of their first differences (differences remove the common ramp).
    ``smooth`` > 1 first averages both over that many samples (the same filter on both, so no
    shift between them): differencing white sensor noise amplifies it, and at 1 kHz it would
    otherwise swamp the ~1 Hz dither the lag is read from."""
    c = np.asarray(command, dtype=np.float64)
    r = np.asarray(response, dtype=np.float64)
    if smooth > 1:
        c, r = uniform_filter1d(c, smooth), uniform_filter1d(r, smooth)
    c, r = np.diff(c), np.diff(r)
    n = min(c.size, r.size)
    c, r = c[:n] - c[:n].mean(), r[:n] - r[:n].mean()
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.fft.rfft(r, nfft) * np.conj(np.fft.rfft(c, nfft)), nfft)
    return int(np.argmax(xc[: max_lag + 1]))


def collect_ramp_data(
    drive: DrivePair,
    n_samples: int,
    seed: int = 0,
    loads: Sequence[float] = (0.0, 0.1, 0.2, 0.3),
    robot_params: RobotParams | None = None,
    dt: float = 1e-3,
    dither_rpm: float = 25.0,
    sensor_noise: float = 0.002,
    spike_rate: float = 1e-3,
    sensor_delay_s: float = 0.02,
    ramp_time_s: float = 10.0,
) -> RampData:
    """Log the drive's response to rpm ramps 0 → +rated → 0 and 0 → −rated → 0, one pair
    per load in ``loads`` (normalised; each jittered slowly by ±0.03), both sides at once
    (pooled: ``n_samples`` counts both). The command carries low-frequency dither; the
    speed sensor adds noise (rad/s std), spikes and a delay. Each half ramp (0 → rated)
    lasts at least ``ramp_time_s`` so the data stay quasi-static; the 1 kHz log is then
    decimated to ``n_samples``. Returns de-spiked, lag-aligned (v = r·θ̇_msr, rpm) pairs."""
    if n_samples < 200:
        raise ControlError(f"n_samples: expected >= 200, got {n_samples}")
    if len(loads) == 0:
        raise ControlError("loads: expected at least one load level")
    rp = robot_params if robot_params is not None else RobotParams()
    rng = np.random.default_rng(seed)
    q = drive.params
    n_seg = 2 * len(loads)
    keep_seg = max(50, n_samples // (2 * n_seg))  # samples kept per segment and side
    decim = max(1, int(np.ceil(2.0 * ramp_time_s / dt / keep_seg)))
    steps_seg = keep_seg * decim
    half = steps_seg // 2
    tri = np.concatenate([np.linspace(0.0, 1.0, half), np.linspace(1.0, 0.0, steps_seg - half)])
    # low-pass dither: white noise through a ~1 Hz first-order filter, normalised to std
    cmd_parts, load_parts = [], []
    for load in loads:
        for sign in (1.0, -1.0):
            white = rng.standard_normal(steps_seg)
            a = np.exp(-2 * np.pi * 1.0 * dt)
            dith = lfilter([1.0 - a], [1.0, -a], white)
            dith *= dither_rpm / max(float(dith.std()), 1e-12)
            cmd_parts.append(sign * q.rated_rpm * tri + dith * tri)  # no dither at rest
            jitter = 0.03 * np.sin(
                2 * np.pi * rng.uniform(0.05, 0.2) * np.arange(steps_seg) * dt
                + rng.uniform(0, 2 * np.pi)
            )
            load_parts.append(np.clip(load + jitter, 0.0, None))
    cmd = np.concatenate(cmd_parts)
    load_sig = np.concatenate(load_parts)
    drive.reset()
    w = np.empty((cmd.size, 2))
    for k in range(cmd.size):
        w[k] = drive.step((cmd[k], cmd[k]), (load_sig[k], load_sig[k]), dt)
    # sensor: delay, noise, spikes
    delay = round(sensor_delay_s / dt)
    meas = np.vstack([np.zeros((delay, 2)), w[: w.shape[0] - delay]])
    meas = meas + sensor_noise * rng.standard_normal(meas.shape)
    spikes = rng.random(meas.shape) < spike_rate
    meas[spikes] += rng.choice([-1.0, 1.0], spikes.sum()) * rng.uniform(0.2, 1.0, spikes.sum())
    # de-spike, align, pool
    clean = np.empty_like(meas)
    removed = 0
    for side in range(2):
        clean[:, side], nrem = hampel(meas[:, side])
        removed += nrem
    lag = estimate_lag(cmd, clean.mean(axis=1), max_lag=round(0.5 / dt), smooth=round(0.05 / dt))
    v = rp.wheel_radius * clean[lag:][::decim]
    rpm = cmd[: cmd.size - lag][::decim]
    return RampData(
        v=v.T.reshape(-1).copy(),
        rpm=np.concatenate([rpm, rpm]),
        lag_samples=lag,
        spikes_removed=removed,
        dt=dt,
    )


@dataclass(frozen=True)
class MinMaxScaler:
    """MATLAB ``mapminmax`` to [−1, 1] with the given min/max (fitted on the training split)."""

    lo: float
    hi: float

    @staticmethod
    def fit(x: ArrayLike) -> MinMaxScaler:
        """Scaler from the data's min and max."""
        x = np.asarray(x, dtype=np.float64)
        lo, hi = float(x.min()), float(x.max())
        if not hi > lo:
            raise ControlError("MinMaxScaler.fit: data has zero range")
        return MinMaxScaler(lo, hi)

    def transform(self, x: ArrayLike) -> FloatArray:
        """Map [lo, hi] → [−1, 1]."""
        return 2.0 * (np.asarray(x, dtype=np.float64) - self.lo) / (self.hi - self.lo) - 1.0

    def inverse(self, y: ArrayLike) -> FloatArray:
        """Map [−1, 1] → [lo, hi]."""
        return (np.asarray(y, dtype=np.float64) + 1.0) * 0.5 * (self.hi - self.lo) + self.lo


@dataclass(frozen=True)
class DataSplit:
    """Scaled train/validation/test arrays and the scalers fitted on the training split."""

    x_train: FloatArray
    t_train: FloatArray
    x_val: FloatArray
    t_val: FloatArray
    x_test: FloatArray
    t_test: FloatArray
    x_scaler: MinMaxScaler
    t_scaler: MinMaxScaler


def split_and_scale(
    x: ArrayLike,
    t: ArrayLike,
    seed: int = 0,
    ratios: tuple[float, float, float] = (0.7, 0.15, 0.15),
) -> DataSplit:
    """Random 70/15/15 split (``dividerand``) and [−1, 1] scaling fitted on training data."""
    x = np.asarray(x, dtype=np.float64).ravel()
    t = np.asarray(t, dtype=np.float64).ravel()
    if x.shape != t.shape:
        raise ControlError(f"split_and_scale: x {x.shape} and t {t.shape} differ in shape")
    if not np.isclose(sum(ratios), 1.0) or min(ratios) < 0:
        raise ControlError(
            f"ratios: expected three non-negative fractions summing to 1, got {ratios}"
        )
    idx = np.random.default_rng(seed).permutation(x.size)
    n_tr = round(ratios[0] * x.size)
    n_va = round(ratios[1] * x.size)
    tr, va, te = idx[:n_tr], idx[n_tr : n_tr + n_va], idx[n_tr + n_va :]
    xs, ts = MinMaxScaler.fit(x[tr]), MinMaxScaler.fit(t[tr])
    return DataSplit(
        xs.transform(x[tr]),
        ts.transform(t[tr]),
        xs.transform(x[va]),
        ts.transform(t[va]),
        xs.transform(x[te]),
        ts.transform(t[te]),
        xs,
        ts,
    )
