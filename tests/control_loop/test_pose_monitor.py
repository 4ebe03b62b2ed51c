"""The pose monitor's gate against analytic cases: time checked both ways, non-finite poses,
a frozen pose detected when the wheels' allowed motion leaves it behind (the detection time
follows from the gate's formula), slip within the allowance accepted, faster-than-the-wheels
rejected, and the false-alarm rate of an honest Gauss–Markov INS stream within the gate's
10⁻⁴ bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.kinematics import SkidSteerKinematics
from control_loop.pose_monitor import (
    PoseGateParams,
    PoseMonitor,
    PoseNoise,
    source_noise,
)
from control_loop.pose_source import make_pose_source
from control_loop.thresholds import CHI2_3DOF_1E4
from vslam.errors import ControlError

DT = 1e-3
R_WHEEL, C_HALF = 0.5, 0.9
W = 0.6  # wheel speed rad/s both sides: v = r·θ̇ = 0.3 m/s straight ahead


def _drive(mon: PoseMonitor, t_end: float, pose_at, rate: float = 20.0,
           start_k: int = 0) -> list[tuple[float, bool]]:
    """Step the monitor along a straight drive at 0.3 m/s (odometry exact), delivering
    ``pose_at(t)`` at ``rate``; returns (t, accepted) per delivery."""
    out = []
    period = round(1.0 / rate / DT)
    for k in range(start_k, round(t_end / DT) + 1):
        t = k * DT
        mon.step(k, W, W)
        if k % period == 0:
            z = pose_at(t)
            if z is not None:
                out.append((t, mon.deliver(t, np.asarray(z[0]), z[1])))
        mon.check_silence(t)
    return out


def _monitor(noise: PoseNoise | None = None, **kw: float) -> PoseMonitor:
    return PoseMonitor(PoseGateParams(**kw), noise if noise is not None else PoseNoise(0, 0),
                       np.zeros(3), DT, 40_000, SkidSteerKinematics(R_WHEEL, C_HALF))


def truth(t: float) -> tuple[np.ndarray, float]:
    return np.array([0.3 * t, 0.0, 0.0]), t


def test_honest_truth_stream_is_accepted_and_held() -> None:
    mon = _monitor()
    res = _drive(mon, 10.0, truth)
    assert all(ok for _, ok in res) and mon.fault is None and mon.suspect is None
    assert mon.n_rejected == 0 and mon.max_d2 < 1.0
    assert (mon.ex, mon.ey) == pytest.approx((3.0, 0.0), abs=1e-9)  # held last pose (t=10)


def test_stamps_are_checked_both_ways() -> None:
    mon = _monitor()
    _drive(mon, 1.0, truth)
    t = 1.0
    assert not mon.deliver(t, np.array([0.3, 0, 0]), t + 0.5)  # from the future
    assert "future" in (mon.suspect or "")
    assert not mon.deliver(t, np.array([0.29, 0, 0]), 0.95)  # older than the last accepted
    assert "not increasing" in (mon.suspect or "")
    assert not mon.deliver(t, np.array([0.3, 0, 0]), 1.0)  # repeated stamp
    assert not mon.deliver(t, np.array([0.3, 0, 0]), math.nan)
    assert not mon.deliver(t, np.array([math.nan, 0, 0]), 1.0 + 1e-3)
    assert mon.fault is None  # suspicion, not yet a confirmed fault


def test_frozen_pose_detected_when_the_allowed_motion_leaves_it() -> None:
    p = PoseGateParams()
    mon = _monitor()
    frozen_at = 5.0

    def frozen(t: float) -> tuple[np.ndarray, float]:
        return truth(min(t, frozen_at))[0], t

    res = _drive(mon, 8.0, frozen)
    first_reject = next(t for t, ok in res if not ok)
    # Analytic, from the gate's definition: until the first rejection every 20 Hz pose is
    # an anchor; against the one ``w`` back, the pose's forward motion must be at least
    # (1 − s_max) × odometry's 0.3·(t − s); frozen, it falls short by ``gap``, and
    # d² = (gap / σ_floor)² (truth: no source noise) rejects above χ²₃(1 − 10⁻⁴).
    expect = None
    for j in range(101, 161):
        t = j * 0.05
        d2 = 0.0
        for w in p.windows_s:
            s_a = math.floor((t - w) / 0.05 + 1e-9) * 0.05
            moved = 0.3 * (min(t, frozen_at) - min(s_a, frozen_at))
            gap = max((1 - p.slip_max) * 0.3 * (t - s_a) - moved, 0.0)
            d2 = max(d2, (gap / p.sigma_floor_xy) ** 2)
        if d2 > CHI2_3DOF_1E4:
            expect = t
            break
    assert expect is not None and expect - frozen_at <= 0.2
    assert first_reject == pytest.approx(expect, abs=1e-6)
    assert mon.fault is not None and mon.fault_t == pytest.approx(first_reject + p.confirm_s,
                                                                  abs=0.051)
    # While rejecting, the estimate dead-reckons from the last accepted pose (frozen poses
    # until the gate saw the freeze: the estimate is behind by what they hid).
    last_ok = max(t for t, ok in res if ok)
    assert mon.stamp == pytest.approx(last_ok)
    assert mon.ex == pytest.approx(0.3 * frozen_at + 0.3 * (8.0 - last_ok), abs=1e-3)


@pytest.mark.parametrize(("factor", "accepted"), [(0.70, True), (1.0, True), (1.10, False),
                                                  (0.55, False)])
def test_slip_within_the_allowance_passes_and_faster_than_the_wheels_does_not(
        factor: float, accepted: bool) -> None:
    # The pose moves at factor × odometry: slip ≤ 35 % (factor ≥ 0.65) is physics; more than
    # the wheels (factor > 1) or more slip than allowed is not.
    mon = _monitor()
    res = _drive(mon, 6.0, lambda t: (np.array([0.3 * factor * t, 0.0, 0.0]), t))
    assert all(ok for _, ok in res) is accepted


def test_a_single_spike_is_rejected_and_the_stream_recovers() -> None:
    mon = _monitor()

    def spike(t: float) -> tuple[np.ndarray, float]:
        z, s = truth(t)
        return (z + np.array([2.0, 0, 0]) if abs(t - 3.0) < 1e-9 else z), s

    res = _drive(mon, 6.0, spike)
    rejected = [t for t, ok in res if not ok]
    assert rejected == [pytest.approx(3.0)]
    assert mon.fault is None and mon.suspect is None


def test_silence_after_a_rejection_is_confirmed_without_a_new_delivery() -> None:
    mon = _monitor()
    _drive(mon, 1.0, truth)
    mon.deliver(1.0, np.array([5.0, 0, 0]), 1.001)  # a jump, then nothing more
    _drive(mon, 1.3, lambda t: None, start_k=1001)
    assert mon.fault is not None
    assert mon.fault_t == pytest.approx(1.0 + PoseGateParams().confirm_s, abs=2 * DT)


def test_honest_ins_stream_false_alarm_rate_within_the_bound() -> None:
    # The INS source's own Gauss–Markov noise, as it declares it; 4 windows per delivery
    # bound the per-delivery false-rejection probability by 4e-4.
    src = make_pose_source("ins", seed=3)
    noise = source_noise(src)
    assert noise.tau == pytest.approx(2.0) and noise.sigma_xy == pytest.approx(0.05 / 2**0.5)
    mon = _monitor(noise)
    n = 0
    for k in range(round(300.0 / DT) + 1):
        t = k * DT
        mon.step(k, W, W)
        m = src.measure(t, np.array([0.3 * t, 0.0, 0.0]))
        if m is not None:
            n += 1
            mon.deliver(t, m[0], m[1])
    assert n == 6000
    assert mon.n_rejected <= 4e-4 * n * 3  # 3× the bound: a seeded draw, not a limit
    assert mon.fault is None


def test_params_are_validated() -> None:
    with pytest.raises(ControlError, match="slip_max"):
        PoseGateParams(slip_max=1.5)
    with pytest.raises(ControlError, match="windows_s"):
        PoseGateParams(windows_s=(0.0, 5.0))
    with pytest.raises(ControlError, match="sigma_xy"):
        PoseNoise(sigma_xy=-1.0)
    assert PoseGateParams.for_terrain("asphalt").slip_max < PoseGateParams.for_terrain(
        "soft-soil").slip_max
