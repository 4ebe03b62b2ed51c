"""control_loop.loop_stages, the accumulators of the closed loop, on step sequences whose
outcome is computed by hand: E statistics frozen once braking starts, wheel RMSE only while
not stopped, the tracking cost with the heading wrapped, the Lyapunov decay check, and the
recorder's rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.loop_stages import LoopMetrics, LoopRecorder, LyapunovCheck
from control_loop.safety import SupervisorState as S

W = ((2.0, 3.0, 5.0), (0.5, 0.25))  # (q_x, q_y, q_α), (r_R, r_L)


def _add(m: LoopMetrics, t: float, state: S, err: float, wheel: tuple[float, float] = (0.0, 0.0),
         pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
         safe: tuple[float, float] = (0.0, 0.0)) -> None:
    m.add(t, int(state), err, err + 0.01, wheel, pose, safe)


def test_e_statistics_stop_at_the_first_braking_step() -> None:
    m = LoopMetrics(W)
    for t, st, e in [(0.0, S.RUN, 0.1), (0.1, S.CAP, 0.3), (0.2, S.CAP, 0.2),
                     (0.3, S.BRAKE, 0.4), (0.4, S.BRAKE, 0.9), (0.5, S.SAFE_STOP, 1.5)]:
        _add(m, t, st, e)
    # counted: 0.1, 0.3, 0.2 and the first braking step 0.4; not 0.9 or 1.5
    assert m.max_e == 0.4 and m.max_e_true == pytest.approx(0.41)
    assert m.rms_e == pytest.approx(math.sqrt((0.01 + 0.09 + 0.04 + 0.16) / 4))
    assert m.capped_steps == 2
    assert (m.brake_t, m.stop_t) == (0.3, 0.5)


def test_wheel_rmse_leaves_out_the_stopped_steps() -> None:
    m = LoopMetrics(W)
    _add(m, 0.0, S.RUN, 0.0, wheel=(0.3, -0.4))  # 0.09 + 0.16
    _add(m, 0.1, S.BRAKE, 0.0, wheel=(0.0, 0.1))  # 0.01
    _add(m, 0.2, S.SAFE_STOP, 0.0, wheel=(5.0, 5.0))  # not counted
    assert m.wheel_rmse == pytest.approx(math.sqrt(0.26 / 4))
    assert LoopMetrics(W).wheel_rmse == 0.0


def test_tracking_cost_weights_and_wraps_the_heading() -> None:
    m = LoopMetrics(W)
    # heading error 2π + 0.1 is 0.1 after wrapping
    _add(m, 0.0, S.RUN, 0.0, pose=(0.1, -0.2, 2 * math.pi + 0.1), safe=(0.4, 0.2))
    _add(m, 0.1, S.RUN, 0.0, pose=(0.0, 0.0, -0.2), safe=(0.0, 0.0))
    step1 = 2.0 * 0.01 + 3.0 * 0.04 + 5.0 * 0.01 + 0.5 * 0.16 + 0.25 * 0.04
    step2 = 5.0 * 0.04
    assert m.tracking_cost(n_steps=4) == pytest.approx((step1 + step2) / 4, rel=1e-12)


def test_lyapunov_check_counts_intervals_that_break_the_decay_bound() -> None:
    """V̄ = e_R² + e_L²; bound V̄̇ ≤ −μV̄ + ℓ with μ = 1, ℓ = 0.5, samples 0.1 s apart."""
    chk = LyapunovCheck(lambda er, el: er * er + el * el, (1.0, 0.5), 0.1)
    assert chk.worst_margin is None and chk.violation_fraction is None
    chk.sample(1.0, 0.0, int(S.RUN))  # V = 1: no previous sample, nothing checked
    chk.sample(0.9, 0.0, int(S.RUN))  # V̄̇ = −1.9: margin −1 + 0.5 + 1.9 = 1.4
    chk.sample(1.0, 0.0, int(S.CAP))  # V̄̇ = +1.9: margin −0.81 + 0.5 − 1.9 = −2.21
    chk.sample(3.0, 0.0, int(S.BRAKE))  # braking: not checked
    assert chk.n_checked == 2 and chk.n_violations == 1
    assert chk.worst_margin == pytest.approx(-2.21)
    assert chk.violation_fraction == 0.5
    unbounded = LyapunovCheck(lambda er, el: er, None, 0.1)
    assert unbounded.sample(2.0, 0.0, int(S.RUN)) == 2.0 and unbounded.worst_margin is None


def test_recorder_returns_the_rows_written() -> None:
    rec = LoopRecorder(5)
    for i in range(3):
        rec.record(0.1 * i, (i, 0.0, 0.0), (i, 0.1, 0.0), (i, 0.0, 0.2), (0.01 * i, 0.02 * i),
                   int(S.RUN), (0.5, 0.4), (0.49, 0.41), np.array([100.0, 90.0]),
                   None if i == 1 else float(i))
    s = rec.series()
    assert len(s["t"]) == 3 and s["pose"].shape == (3, 3)
    np.testing.assert_allclose(s["E_true"], [0.0, 0.02, 0.04])
    np.testing.assert_array_equal(s["lyapunov"][[0, 2]], [0.0, 2.0])
    assert math.isnan(s["lyapunov"][1])  # not sampled on that row
    np.testing.assert_array_equal(s["rpm"][2], [100.0, 90.0])
