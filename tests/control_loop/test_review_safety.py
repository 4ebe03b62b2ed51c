"""Adversarial review of the safety barrier (session 9): the supervisor's clock handling, the
pose monitor's treatment of the known start pose and of non-finite odometry, and how
``loop_stages`` feeds both (age of the pose, suspicion vs fault, E-stop, dropout).

The supervisor-clock tests, the first-pose / start-anchor tests and the NaN-odometry test
were strict xfails showing bugs, and pass since the fixes on branch s9-safety; the others
confirm promises that were not yet tested. Every expected value is derived by hand in a comment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.kinematics import SkidSteerKinematics
from control_loop.loop_stages import Actuation, PosePredictor, WheelSensors
from control_loop.plant import FloatArray
from control_loop.pose_monitor import PoseGateParams, PoseMonitor, PoseNoise, source_noise
from control_loop.pose_source import SampledPoseSource, make_pose_source
from control_loop.safety import SafetyParams, SafetySupervisor, SupervisorState
from vslam.errors import ControlError

S = SupervisorState
DT = 1e-3
R_WHEEL, C_HALF = 0.5, 0.9
W = 0.6  # both wheels: v = r·θ̇ = 0.3 m/s straight ahead


def _monitor(noise: PoseNoise | None = None, n_steps: int = 10_000) -> PoseMonitor:
    """A monitor at the origin on the robot's geometry (soft-soil allowances)."""
    return PoseMonitor(PoseGateParams(), noise if noise is not None else PoseNoise(0, 0),
                       np.zeros(3), DT, n_steps, SkidSteerKinematics(R_WHEEL, C_HALF))


def _braking_from(right: float, left: float) -> SafetySupervisor:
    """A supervisor that ran at (right, left) at t = 1.0 and crossed the barrier at 1.001."""
    sup = SafetySupervisor()
    sup.filter_floats(right, left, 0.1, 0.0, 1.0)
    sup.filter_floats(right, left, 0.5, 0.0, 1.001)
    assert sup.state == S.BRAKE
    return sup


# --------------------------------------------------------------------------- supervisor clock
def test_nan_clock_at_brake_start_still_ends_in_a_stop() -> None:
    """A NaN time when braking starts must be refused or still brake to a stop in T = v/θ̈."""
    sup = SafetySupervisor()
    sup.filter_floats(0.5, 0.5, 0.1, 0.0, 0.0)
    try:
        sup.filter_floats(0.5, 0.5, 0.5, 0.0, math.nan)  # E = 0.5 >= O: brake
    except ControlError:
        return  # refusing the clock is a correct answer
    top = 0.0
    for i in range(1, 4001):  # 4 s; from 0.5 rad/s at θ̈ = 0.2 rad/s² the stop takes 2.5 s
        r, lft = sup.filter_floats(0.8, 0.8, 0.5, 0.0, i * DT)
        top = max(top, r, lft)
    assert sup.state == S.SAFE_STOP
    assert top <= 0.5  # never faster than when braking began


@pytest.mark.parametrize("cmd", [(math.nan, math.nan), (5.0, 5.0)])
def test_nan_clock_while_braking_gives_a_finite_command_inside_the_envelope(
        cmd: tuple[float, float]) -> None:
    """The docstring's 'never NaN/Inf' and the falling envelope must hold for a NaN time."""
    sup = _braking_from(0.5, 0.5)
    try:
        out = sup.filter_floats(cmd[0], cmd[1], 0.5, 0.0, math.nan)
    except ControlError:
        return
    assert all(math.isfinite(v) for v in out)
    assert max(out) <= 0.5  # the envelope started at 0.5 rad/s and only falls


def test_nan_clock_does_not_switch_off_the_suspicion_envelope() -> None:
    """While the pose stays suspect the limit must keep falling at θ̈ after a NaN time."""
    sup = SafetySupervisor()
    sup.filter_floats(0.7, 0.7, 0.05, 0.0, 0.0)
    for i in range(1, 1000):
        sup.filter_floats(0.7, 0.7, 0.05, 0.0, i * DT, pose_suspect="gate")
    try:
        sup.filter_floats(0.7, 0.7, 0.05, 0.0, math.nan, pose_suspect="gate")
    except ControlError:
        return
    out = (0.0, 0.0)
    for i in range(1001, 3000):
        out = sup.filter_floats(0.7, 0.7, 0.05, 0.0, i * DT, pose_suspect="gate")
    # envelope 0.7 − 0.2·(≈3 s of suspicion) ≈ 0.1; allow up to 0.7 − 0.2·2 = 0.3
    assert max(out) <= 0.3


@pytest.mark.parametrize(("cmd", "times"), [
    ((math.nan, math.nan), (-2.0,)),  # frac = 1 + 3.001/3 ≈ 2: 0.6 → 1.2 rad/s
    ((0.8, 0.8), (0.0, 0.5, 1.0)),  # envelope 0.6·(1 + 0.5/3); rate limit lets it climb
])
def test_clock_going_backwards_never_raises_the_braking_command(
        cmd: tuple[float, float], times: tuple[float, ...]) -> None:
    """In BRAKE no wheel may exceed the speed braking began at (0.6), whatever the clock."""
    sup = _braking_from(0.6, 0.3)
    outs = []
    try:
        for t in times:
            outs.append(sup.filter_floats(cmd[0], cmd[1], 0.5, 0.0, t))
    except ControlError:
        return
    top = max(max(o) for o in outs)
    assert top <= 0.6 + 1e-12
    assert top <= sup.params.theta_dot_max


# --------------------------------------------------------------------------- supervisor promises
def test_stale_and_future_limits_are_inclusive_at_the_threshold() -> None:
    """'Older than pose_timeout_s' and 'more than clock_tolerance_s ahead' brake, the limit not."""
    p = SafetyParams()
    for age, brakes in [(p.pose_timeout_s, False), (p.pose_timeout_s + 1e-6, True),
                        (-p.clock_tolerance_s, False), (-p.clock_tolerance_s - 1e-6, True)]:
        sup = SafetySupervisor(p)
        sup.filter_floats(0.5, 0.5, 0.05, 0.0, 0.0)
        sup.filter_floats(0.5, 0.5, 0.05, age, DT)
        assert (sup.state == S.BRAKE) is brakes, age


def test_cap_law_uses_the_tightened_barrier() -> None:
    """With margin m the CAP law runs from cap_start·(O−m) to O−m: the midpoint limits to 0.52."""
    sup = SafetySupervisor(SafetyParams(measurement_margin=0.1))
    # O − m = 0.3, E_cap = 0.24; E = 0.27 is half way: limit = 0.8·(1 − 0.7·0.5) = 0.52,
    # the faster wheel 0.8 → 0.52 and the other keeps the ratio: 0.4 → 0.26.
    out = sup.filter_floats(0.8, 0.4, 0.27, 0.0, 0.0)
    assert sup.state == S.CAP
    assert out == pytest.approx((0.52, 0.26), abs=1e-12)


def test_reset_with_a_standing_pose_fault_relatches_at_once() -> None:
    """An operator reset cannot restart the robot while the monitor still reports a fault."""
    sup = SafetySupervisor()
    sup.filter_floats(0.5, 0.5, 0.05, 0.0, 0.0)
    sup.estop(0.1)
    sup.reset(1.0)
    # after reset the last command is 0, so braking from 0 ends at once: SAFE_STOP, output 0
    out = sup.filter_floats(0.5, 0.5, 0.05, 0.0, 1.001, pose_fault="frozen pose")
    assert out == (0.0, 0.0) and sup.latched
    assert sup.stop_reason == "pose fault: frozen pose"


# --------------------------------------------------------------------------- pose monitor
def test_first_pose_is_checked_against_the_known_start_pose() -> None:
    """Exact poses offset 0.35 m sideways from the start pose (70 σ_floor) must be rejected."""
    mon = _monitor()
    verdicts = []
    for k in range(3001):
        t = k * DT
        mon.step(k, W, W)
        if k % 50 == 0:
            verdicts.append(mon.deliver(t, np.array([0.3 * t, 0.35, 0.0]), t))
    # against the start anchor the lateral residual is 0.35 m, d² ≈ (0.35 / 0.005)² ≈ 4900
    assert not verdicts[0]
    assert mon.suspect is not None or mon.fault is not None


def test_honest_ins_missing_its_first_capture_keeps_the_false_alarm_bound() -> None:
    """An honest Gauss–Markov INS is rejected ≤ 7·10⁻⁴ per pose, even if capture 0 is lost."""
    n_runs, runs_rejected = 150, 0
    for seed in range(n_runs):
        src = make_pose_source("ins", seed)
        mon = PoseMonitor(PoseGateParams(), source_noise(src), np.zeros(3), DT, 1000,
                          SkidSteerKinematics(R_WHEEL, C_HALF))
        first, rejected = True, False
        for k in range(1001):  # 1 s standing still: 19 poses after the lost one
            t = k * DT
            mon.step(k, 0.0, 0.0)
            m = src.measure(t, np.zeros(3))
            if m is None:
                continue
            if first:  # the stamp-0 capture is lost in transit
                first = False
                continue
            rejected |= not mon.deliver(t, m[0], m[1])
        runs_rejected += rejected
    # bound: 19 poses × 7e-4 ≈ 1.3 % of runs (≈ 2 of 150); allow 6 (3× the bound)
    assert runs_rejected <= 6


def test_nan_odometry_does_not_switch_the_gate_off() -> None:
    """After a NaN wheel speed the gate must refuse it or keep rejecting impossible poses."""
    mon = _monitor()
    try:
        for k in range(1001):
            t = k * DT
            mon.step(k, math.nan if k == 500 else W, W)
            if k % 50 == 0:
                jump = 100.0 if k > 600 else 0.0
                ok = mon.deliver(t, np.array([0.3 * t + jump, 0.0, 0.0]), t)
    except ControlError:
        return
    assert not ok  # 100 m in 50 ms on wheels doing 0.3 m/s


def test_future_stamp_tolerance_of_monitor_and_supervisor_agree() -> None:
    """A pose the monitor accepts 15 ms ahead gives age −0.015 s, which the supervisor accepts."""
    mon = _monitor()
    for k in range(101):
        mon.step(k, W, W)
    t = 0.1
    assert not mon.deliver(t, np.array([0.3 * 0.1201, 0.0, 0.0]), t + 0.0201)  # 20.1 ms ahead
    assert "future" in (mon.suspect or "")
    assert mon.deliver(t, np.array([0.3 * 0.115, 0.0, 0.0]), t + 0.015)  # inside the 20 ms
    age = t - mon.stamp
    assert age == pytest.approx(-0.015, abs=1e-12)
    sup = SafetySupervisor()
    sup.filter_floats(0.5, 0.5, 0.05, 0.0, t - DT)
    sup.filter_floats(0.5, 0.5, 0.05, age, t)
    assert sup.state == S.RUN


# --------------------------------------------------------------------------- loop_stages feed
def test_pose_predictor_age_is_time_since_capture_of_the_last_accepted_pose() -> None:
    """With a 50 ms delay at 20 Hz the age is t − (newest capture delivered), and 0.1 s at most."""
    src = SampledPoseSource(rate_hz=20.0, delay_s=0.05)
    pred = PosePredictor(src, _monitor())
    for k in range(1001):
        t = k * DT
        *_, age = pred.update(k, t, np.array([0.3 * t, 0.0, 0.0]), W, W)
        # capture j·0.05 arrives at j·0.05 + 0.05: the newest delivered is floor(t/0.05)−1
        j = math.floor(t / 0.05 + 1e-9) - 1
        newest = max(j, 0) * 0.05
        assert age == pytest.approx(t - newest, abs=1e-9), t
        assert age <= 0.1 + 1e-9 or t < 0.05 + 1e-9


def test_rejected_poses_do_not_refresh_the_pose_age() -> None:
    """After a 2 m jump the age keeps growing from the last good stamp until the stale stop."""
    src = SampledPoseSource(rate_hz=20.0, delay_s=0.0)
    pred = PosePredictor(src, _monitor())
    ages = {}
    for k in range(601):
        t = k * DT
        true = np.array([0.3 * t + (2.0 if t >= 0.3 - 1e-9 else 0.0), 0.0, 0.0])
        *_, ages[k] = pred.update(k, t, true, W, W)
    # the last honest capture is at 0.25 s: at 0.6 s the age is 0.35 s (> the 0.25 s timeout)
    assert ages[600] == pytest.approx(0.35, abs=1e-9)
    assert pred.monitor.fault is not None


class _LinearLow:
    """Stand-in low level: rpm = 1000 × wheel reference (records the calls)."""

    def __init__(self, out: tuple[float, float] | None = None) -> None:
        self.calls = 0
        self.out = out

    def command(self, theta_dot_ref: FloatArray, theta_dot_meas: FloatArray, E: float,
                dt: float) -> FloatArray:
        """Linear rpm, or the fixed ``out`` when given."""
        self.calls += 1
        return np.array(self.out) if self.out is not None else 1000.0 * theta_dot_ref


def test_actuation_passes_suspicion_as_a_slowdown_and_a_fault_as_a_brake() -> None:
    """The monitor's suspect must reach the supervisor as pose_suspect, its fault as pose_fault."""
    mon = _monitor()
    sup = SafetySupervisor()
    act = Actuation(sup, _LinearLow(), 1e-3, DT)
    mon.step(0, 0.0, 0.0)
    assert mon.deliver(0.0, np.zeros(3), 0.0)  # the honest first pose
    for k in range(1, 51):
        mon.step(k, 0.0, 0.0)
    act.step(0.0, (0.5, 0.5), 0.05, 0.0, True, mon, 0.0, 0.0)
    assert sup.state == S.RUN
    assert not mon.deliver(0.05, np.array([1.0, 0.0, 0.0]), 0.05)  # 1 m while standing still
    act.step(0.05, (0.5, 0.5), 0.05, 0.0, True, mon, 0.0, 0.0)
    assert sup.state == S.CAP and sup.transitions[-1].reason.startswith("pose suspect: pose inc")
    for k in range(51, 251):
        mon.step(k, 0.0, 0.0)
    assert not mon.deliver(0.25, np.array([1.0, 0.0, 0.0]), 0.25)  # rejected for 0.2 s: fault
    assert mon.fault is not None
    act.step(0.25, (0.5, 0.5), 0.05, 0.0, True, mon, 0.0, 0.0)
    assert sup.state in (S.BRAKE, S.SAFE_STOP)
    assert sup.stop_reason is not None and sup.stop_reason.startswith("pose fault: pose inc")


def test_actuation_estops_on_a_non_finite_rpm_and_stays_off() -> None:
    """A NaN rpm from the low level latches an E-stop and no rpm reaches the drives after it."""
    mon = _monitor()
    sup = SafetySupervisor()
    act = Actuation(sup, _LinearLow((math.nan, 100.0)), 1e-3, DT)
    _, _, rpm = act.step(0.0, (0.5, 0.5), 0.05, 0.0, True, mon, 0.0, 0.0)
    assert sup.latched and sup.stop_reason == "non-finite actuator command"
    np.testing.assert_array_equal(rpm, [0.0, 0.0])
    safe_r, safe_l, rpm = act.step(DT, (0.5, 0.5), 0.05, 0.0, True, mon, 0.0, 0.0)
    assert (safe_r, safe_l) == (0.0, 0.0)
    np.testing.assert_array_equal(rpm, [0.0, 0.0])


def test_actuation_switches_motors_off_at_a_near_zero_command() -> None:
    """Both safe speeds at or below zero_speed_cmd: 0 rpm, the low level is not asked."""
    low = _LinearLow()
    act = Actuation(SafetySupervisor(), low, 1e-3, DT)
    _, _, rpm = act.step(0.0, (1e-3, -0.2), 0.05, 0.0, True, _monitor(), 0.0, 0.0)
    np.testing.assert_array_equal(rpm, [0.0, 0.0])
    assert low.calls == 0
    _, _, rpm = act.step(DT, (0.2, 0.0), 0.05, 0.0, True, _monitor(), 0.0, 0.0)
    np.testing.assert_allclose(rpm, [200.0, 0.0])  # 1000 × (0.2, 0)
    assert low.calls == 1


class _Drives:
    """Drives stand-in holding a fixed wheel speed."""

    def __init__(self, speed: tuple[float, float]) -> None:
        self.wheel_speed = np.array(speed)

    def step(self, rpm_cmd: FloatArray, load: FloatArray, dt: float) -> FloatArray:
        """Not used here."""
        return self.wheel_speed


def test_a_non_finite_wheel_reading_is_a_dropout_that_brakes() -> None:
    """A NaN drive speed reads (0, 0, not ok) and the supervisor brakes on 'sensor dropout'."""
    assert WheelSensors(_Drives((0.4, 0.4)), 0.0, 10, 0).read(3) == (0.4, 0.4, True)
    wr, wl, ok = WheelSensors(_Drives((math.nan, 0.4)), 0.0, 10, 0).read(3)
    assert (wr, wl, ok) == (0.0, 0.0, False)
    sup = SafetySupervisor()
    sup.filter_floats(0.5, 0.5, 0.05, 0.0, 0.0)
    Actuation(sup, _LinearLow(), 1e-3, DT).step(DT, (0.5, 0.5), 0.05, 0.0, ok, _monitor(),
                                                wr, wl)
    assert sup.state == S.BRAKE and sup.stop_reason == "sensor dropout"
