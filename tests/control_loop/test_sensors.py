"""Sensor and command-channel models: delay in samples, quantisation, noise level, slew
limit, the ideal pass-through, and bad parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.sensors import (
    DEFAULT_WHEEL_QUANTUM,
    CommandChannel,
    CommandModel,
    SensorModel,
    WheelSpeedSensor,
)
from vslam.errors import ControlError


def test_delay_is_whole_samples_and_starts_at_rest() -> None:
    s = WheelSpeedSensor(SensorModel(0.0, 0.0, 3e-3), dt=1e-3)
    out = [s.measure(np.array([float(k), -float(k)])) for k in range(1, 8)]
    # reading at step k is the true value of step k-3; zeros before that
    np.testing.assert_allclose([o[0] for o in out], [0, 0, 0, 1, 2, 3, 4])
    np.testing.assert_allclose([o[1] for o in out], [0, 0, 0, -1, -2, -3, -4])
    s.reset()
    assert s.measure(np.array([5.0, 5.0]))[0] == 0.0


def test_ideal_sensor_passes_through_and_quantum_rounds() -> None:
    ideal = WheelSpeedSensor(SensorModel.ideal(), dt=1e-3)
    x = np.array([0.123456, -0.5])
    np.testing.assert_array_equal(ideal.measure(x), x)
    q = WheelSpeedSensor(SensorModel(0.0, 0.01, 0.0), dt=1e-3)
    np.testing.assert_allclose(q.measure(np.array([0.1234, -0.0151])), [0.12, -0.02])
    # default quantum: 0.1 rpm of the motor shaft through the 5:1 gear
    assert pytest.approx(0.1 * 2 * math.pi / 60 / 5) == DEFAULT_WHEEL_QUANTUM


def test_noise_level_and_seed() -> None:
    m = SensorModel(noise_std=0.005, quantum=0.0, delay=0.0)
    a = WheelSpeedSensor(m, 1e-3, seed=3)
    y = np.array([a.measure(np.array([0.6, 0.6])) for _ in range(20000)])
    assert np.std(y - 0.6) == pytest.approx(0.005, rel=0.03)
    assert abs(np.mean(y - 0.6)) < 1e-4
    b = WheelSpeedSensor(m, 1e-3, seed=3)
    np.testing.assert_array_equal(b.measure(np.array([0.6, 0.6])), y[0])


def test_command_channel_quantises_and_slews() -> None:
    c = CommandChannel(CommandModel(quantum=1.0))
    np.testing.assert_array_equal(c.apply(np.array([900.4, -12.6]), 1e-3), [900.0, -13.0])
    slew = CommandChannel(CommandModel(quantum=0.0, max_rate=1000.0))
    out = [slew.apply(np.array([100.0, -100.0]), 1e-3)[0] for _ in range(5)]
    np.testing.assert_allclose(out, [1.0, 2.0, 3.0, 4.0, 5.0])


@pytest.mark.parametrize(
    "bad",
    [
        lambda: SensorModel(noise_std=-1.0),
        lambda: SensorModel(delay=float("nan")),
        lambda: CommandModel(quantum=-1.0),
        lambda: CommandModel(max_rate=0.0),
        lambda: WheelSpeedSensor(SensorModel(), dt=0.0),
    ],
)
def test_bad_parameters_raise(bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ControlError):
        bad()
