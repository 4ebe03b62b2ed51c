"""stepinfo against analytic second-order step responses (MATLAB definitions)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from control_loop.stepinfo import stepinfo
from vslam.errors import ControlError


def _second_order(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    wd = wn * np.sqrt(1 - zeta**2)
    phi = np.arccos(zeta)
    return 1 - np.exp(-zeta * wn * t) / np.sqrt(1 - zeta**2) * np.sin(wd * t + phi)


@pytest.mark.parametrize(("zeta", "wn", "amp"), [(0.2, 2.0, 1.0), (0.5, 1.0, 0.3), (0.7, 5.0, 2.0)])
def test_matches_analytic_second_order(zeta: float, wn: float, amp: float) -> None:
    dt = 1e-4
    t = np.arange(0.0, 60.0 / (zeta * wn), dt)
    y = amp * _second_order(t, zeta, wn)
    info = stepinfo(t, y, reference=amp, y_final=amp)
    wd = wn * np.sqrt(1 - zeta**2)
    # textbook: Mp = exp(-pi zeta / sqrt(1 - zeta^2)), t_p = pi / w_d
    assert info.overshoot == pytest.approx(
        amp * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-6
    )
    assert info.peak_time == pytest.approx(np.pi / wd, abs=dt)
    # settling: last time |y - 1| = 0.02 (root of the analytic response near the last exit)
    f = lambda s: abs(_second_order(np.array([s]), zeta, wn)[0] - 1) - 0.02  # noqa: E731
    outside = np.abs(y / amp - 1) > 0.02
    k = int(np.nonzero(outside)[0][-1])
    ts = brentq(f, t[k] - dt, t[k + 1] + dt)
    assert info.settling_time == pytest.approx(ts, abs=dt)
    # envelope bound: t_s <= -ln(0.02 sqrt(1 - zeta^2)) / (zeta wn)
    assert info.settling_time <= -np.log(0.02 * np.sqrt(1 - zeta**2)) / (zeta * wn) + dt
    assert info.steady_state_error == pytest.approx(0.0, abs=1e-9 * amp)


def test_first_order_rise_time_and_sse() -> None:
    t = np.linspace(0, 20, 200_001)
    y = 0.9 * (1 - np.exp(-t))  # settles 10 % below the reference 1.0
    info = stepinfo(t, y, reference=1.0, y_final=0.9)
    assert info.rise_time == pytest.approx(np.log(9.0), abs=1e-3)  # t90 - t10 = ln 9 tau
    assert info.overshoot == pytest.approx(0.0, abs=1e-9)
    assert info.steady_state_error == pytest.approx(0.1, abs=1e-6)
    assert info.settling_time == pytest.approx(-np.log(0.02), abs=1e-3)


def test_bad_input() -> None:
    with pytest.raises(ControlError, match="same length"):
        stepinfo([0, 1, 2], [0, 1])
    with pytest.raises(ControlError, match="zero step"):
        stepinfo([0, 1, 2], [0, 0, 0])
    with pytest.raises(ControlError, match="increasing"):
        stepinfo([0, 2, 1], [0, 1, 1])
