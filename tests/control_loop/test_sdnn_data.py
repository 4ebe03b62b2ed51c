"""control_loop.sdnn_data: Hampel de-spiking against a loop-by-loop reference and on
signals whose moving median is known, the lag estimate against a direct cross-correlation,
the ramp log's exact responses to a known extra delay and wheel radius, min/max scaling
and the random split's partition and pairing. (The basic de-spike/lag cases, the collected
data's size and range and the split sizes are in test_sdnn.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from control_loop.actuator import DrivePair
from control_loop.robot import RobotParams
from control_loop.sdnn_data import (
    MinMaxScaler,
    RampData,
    collect_ramp_data,
    estimate_lag,
    hampel,
    split_and_scale,
)
from vslam.errors import ControlError


def _hampel_reference(x: np.ndarray, k: int, n_sigmas: float) -> tuple[np.ndarray, int]:
    """The Hampel filter written out: edge-replicated windows of 2k+1, moving median, MAD
    about it (also windowed), scale 1.4826·max(MAD, 1e-9 + 1e-6·|median|)."""
    pad = np.pad(x, k, mode="edge")
    med = np.array([np.median(pad[i : i + 2 * k + 1]) for i in range(x.size)])
    dev = np.pad(np.abs(x - med), k, mode="edge")
    mad = np.array([np.median(dev[i : i + 2 * k + 1]) for i in range(x.size)])
    scale = 1.4826 * np.maximum(mad, 1e-9 + 1e-6 * np.abs(med))
    bad = np.abs(x - med) > n_sigmas * scale
    return np.where(bad, med, x), int(bad.sum())


def _xcorr_lag(c: np.ndarray, r: np.ndarray, max_lag: int) -> int:
    """Lag by direct dot products of the mean-removed first differences (no FFT)."""
    dc, dr = np.diff(c), np.diff(r)
    dc, dr = dc - dc.mean(), dr - dr.mean()
    n = dc.size
    return int(np.argmax([dr[k:] @ dc[: n - k] for k in range(max_lag + 1)]))


def test_hampel_matches_a_loop_reference_including_the_edges() -> None:
    """On noisy data with spikes (some at the very ends) the filter equals the written-out
    reference sample for sample, count included."""
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.standard_normal(300)) * 0.1 + 0.05 * rng.standard_normal(300)
    x[[0, 2, 50, 51, 170, 298]] += np.array([3.0, -4.0, 2.5, 2.5, -3.0, 5.0])
    for k, ns in ((3, 3.0), (7, 4.0)):
        out, n = hampel(x, half_window=k, n_sigmas=ns)
        ref, n_ref = _hampel_reference(x, k, ns)
        np.testing.assert_array_equal(out, ref)
        assert n == n_ref and n >= 4


def test_hampel_on_a_ramp_replaces_only_the_spikes() -> None:
    """A linear ramp is its own moving median, so only the 4 isolated spikes are replaced, each
    by a median at most one ramp step (0.01) from the true value (the spike pushes the
    window's median up one rank)."""
    x = np.arange(1000) * 0.01
    y = x.copy()
    y[[100, 300, 500, 700]] += 5.0
    out, n = hampel(y)
    assert n == 4
    np.testing.assert_allclose(out, x, atol=0.01 + 1e-12)
    np.testing.assert_array_equal(np.delete(out, [100, 300, 500, 700]),
                                  np.delete(x, [100, 300, 500, 700]))


def test_hampel_leaves_clean_constant_data_alone_and_returns_a_copy() -> None:
    """A constant signal: nothing flagged, output equal but not the input object; one spike on
    it is replaced by exactly the constant (MAD 0, the floored scale still flags it)."""
    x = np.full(200, 1.5)
    out, n = hampel(x)
    assert n == 0 and out is not x
    np.testing.assert_array_equal(out, x)
    x[120] = 1.6
    out, n = hampel(x)
    assert n == 1 and out[120] == 1.5


@pytest.mark.parametrize("lag", [0, 1, 13, 90])
def test_estimate_lag_matches_direct_cross_correlation(lag: int) -> None:
    """The FFT cross-correlation gives the same argmax as explicit dot products, and finds a
    pure delay of a noisy random walk exactly."""
    rng = np.random.default_rng(lag)
    cmd = np.cumsum(rng.standard_normal(3000))
    resp = np.concatenate([np.zeros(lag), cmd[: cmd.size - lag]])
    resp = resp + 0.1 * rng.standard_normal(resp.size)
    got = estimate_lag(cmd, resp, max_lag=120)
    assert got == lag
    assert got == _xcorr_lag(cmd, resp, 120)


def test_estimate_lag_searches_only_up_to_max_lag() -> None:
    """A 60-sample delay searched within [0, 20] returns the direct correlation's argmax in
    that window, never more than 20."""
    rng = np.random.default_rng(9)
    cmd = np.cumsum(rng.standard_normal(2000))
    resp = np.concatenate([np.zeros(60), cmd[:-60]])
    got = estimate_lag(cmd, resp, max_lag=20)
    assert 0 <= got <= 20
    assert got == _xcorr_lag(cmd, resp, 20)


def _ramp(**kw: object) -> RampData:
    """A small noise- and spike-free ramp log (1 load, 1 s half ramps: ~4,000 drive steps)."""
    args: dict[str, object] = {"loads": (0.1,), "ramp_time_s": 1.0, "sensor_noise": 0.0,
                               "spike_rate": 0.0, "seed": 3}
    args.update(kw)
    return collect_ramp_data(DrivePair(seed=0), 200, **args)  # type: ignore[arg-type]


def test_ramp_lag_grows_by_exactly_the_added_sensor_delay() -> None:
    """Same drive, same dither, no sensor noise: moving the sensor delay from 20 ms to 60 ms
    (dt = 1 ms) must raise the estimated lag by exactly 40 samples."""
    a = _ramp(sensor_delay_s=0.02)
    b = _ramp(sensor_delay_s=0.06)
    assert b.lag_samples - a.lag_samples == 40


def test_ramp_speed_is_wheel_radius_times_wheel_speed_and_sides_pool() -> None:
    """v = r·θ̇: doubling the wheel radius doubles v exactly (same drive run); the pooled rpm
    is the same command listed once per side, and v has one entry per rpm entry."""
    a = _ramp(sensor_delay_s=0.02)
    b = _ramp(sensor_delay_s=0.02, robot_params=RobotParams(wheel_radius=1.0))
    np.testing.assert_allclose(b.v, 2.0 * a.v, rtol=1e-15)
    rpm = a.rpm
    half = rpm.size // 2
    assert rpm.size == a.v.size == 2 * half
    np.testing.assert_array_equal(rpm[:half], rpm[half:])
    assert a.dt == 1e-3
    # both signs are ramped: forward commands give forward speed on both sides
    fwd = rpm[:half] > 500
    assert np.all(a.v[:half][fwd] > 0) and np.all(a.v[half:][fwd] > 0)
    assert np.all(a.v[:half][rpm[:half] < -500] < 0)


def test_ramp_needs_a_load_level() -> None:
    """An empty load list is rejected before any simulation."""
    with pytest.raises(ControlError, match="loads"):
        collect_ramp_data(DrivePair(), 400, loads=())


def test_min_max_scaler_maps_the_range_to_minus_one_one() -> None:
    """fit takes the data's min/max; transform is 2(x − lo)/(hi − lo) − 1 (hand values) and
    inverse undoes it; zero-range data cannot be scaled."""
    s = MinMaxScaler.fit([4.0, -2.0, 1.0, 10.0])
    assert (s.lo, s.hi) == (-2.0, 10.0)
    np.testing.assert_allclose(s.transform([-2.0, 4.0, 10.0, 13.0]), [-1.0, 0.0, 1.0, 1.5])
    y = np.random.default_rng(0).uniform(-3, 3, 50)
    np.testing.assert_allclose(s.transform(s.inverse(y)), y, atol=1e-14)
    with pytest.raises(ControlError, match="zero range"):
        MinMaxScaler.fit([2.0, 2.0, 2.0])


def test_split_is_a_partition_that_keeps_pairs_and_scales_by_training_data() -> None:
    """Integer x (ids) with t = 3x + 1: unscaling the three splits gives disjoint id sets
    covering every sample once, each t still paired with its x, and both scalers' lo/hi are
    the training split's own min/max (so other splits may fall outside [−1, 1])."""
    n = 101
    x = np.arange(n, dtype=float)
    sp = split_and_scale(x, 3.0 * x + 1.0, seed=4)
    parts = [(sp.x_train, sp.t_train), (sp.x_val, sp.t_val), (sp.x_test, sp.t_test)]
    ids = [np.rint(sp.x_scaler.inverse(xs)).astype(int) for xs, _ in parts]
    assert [i.size for i in ids] == [round(0.7 * n), round(0.15 * n), n - 71 - 15]
    np.testing.assert_array_equal(np.sort(np.concatenate(ids)), np.arange(n))
    for xs, ts in parts:
        np.testing.assert_allclose(sp.t_scaler.inverse(ts), 3.0 * sp.x_scaler.inverse(xs) + 1.0,
                                   atol=1e-9)
    assert (sp.x_scaler.lo, sp.x_scaler.hi) == (ids[0].min(), ids[0].max())
    assert (sp.t_scaler.lo, sp.t_scaler.hi) == (3 * ids[0].min() + 1, 3 * ids[0].max() + 1)


def test_split_is_seeded_and_honours_custom_ratios() -> None:
    """Same seed, same split; another seed, another; ratios (1, 0, 0) keep everything for
    training, and an 80/20/0 split has an empty test set."""
    x = np.linspace(0.0, 1.0, 40)
    a, b, c = (split_and_scale(x, x**2, seed=s) for s in (1, 1, 2))
    np.testing.assert_array_equal(a.x_val, b.x_val)
    assert not np.array_equal(a.x_val, c.x_val)
    full = split_and_scale(x, x**2, ratios=(1.0, 0.0, 0.0))
    assert full.x_train.size == 40 and full.x_val.size == full.x_test.size == 0
    tv = split_and_scale(x, x**2, ratios=(0.8, 0.2, 0.0))
    assert (tv.x_train.size, tv.x_val.size, tv.x_test.size) == (32, 8, 0)


def test_split_rejects_mismatched_data_and_bad_ratios() -> None:
    """x and t of different sizes, ratios not summing to 1, and negative ratios all raise."""
    x = np.linspace(0.0, 1.0, 20)
    with pytest.raises(ControlError, match="differ in shape"):
        split_and_scale(x, x[:-1])
    for ratios in ((0.7, 0.2, 0.2), (1.2, -0.1, -0.1)):
        with pytest.raises(ControlError, match="ratios"):
            split_and_scale(x, x, ratios=ratios)


@pytest.mark.parametrize("seed", [1, 2])
def test_ramp_lag_holds_under_the_default_sensor_noise(seed: int) -> None:
    """With the default 0.002 rad/s sensor noise the lag read from the ramps is the noise-free
    one (±2 samples) and still grows by the added 40 ms of sensor delay (±2): unsmoothed first
    differences of the 1 kHz log were noise-dominated (measured: 89-213 samples where the
    noise-free lag was 137 or 176)."""
    quiet = _ramp(sensor_delay_s=0.02, seed=seed).lag_samples
    noisy = _ramp(sensor_delay_s=0.02, sensor_noise=0.002, seed=seed).lag_samples
    later = _ramp(sensor_delay_s=0.06, sensor_noise=0.002, seed=seed).lag_samples
    assert abs(noisy - quiet) <= 2
    assert abs((later - noisy) - 40) <= 2


def test_smoothing_does_not_shift_a_clean_lag() -> None:
    """The same moving average on both signals leaves a pure delay where it was."""
    rng = np.random.default_rng(4)
    cmd = np.cumsum(rng.standard_normal(4000))
    resp = np.concatenate([np.zeros(37), cmd[:-37]])
    assert estimate_lag(cmd, resp, max_lag=200, smooth=50) == 37
