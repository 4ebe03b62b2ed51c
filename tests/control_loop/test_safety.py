"""Tests of the safety supervisor's state machine: transitions, capping law, braking profile,
latching, reset, E-stop and non-finite inputs (output always finite)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_loop.safety import SafetyParams, SafetySupervisor, SupervisorState
from vslam.errors import ControlError

S = SupervisorState
DT = 1e-3


def run_brake(sup: SafetySupervisor, t0: float, cmd: tuple[float, float]) -> np.ndarray:
    """Feed a good command and a small error until the latched stop; return outputs."""
    outs = []
    t = t0
    while sup.state != S.SAFE_STOP and t < t0 + 20.0:
        outs.append(sup.filter(np.array(cmd), 0.0, 0.0, t))
        t += DT
    return np.array(outs)


def test_run_passes_commands_and_clips_to_box() -> None:
    sup = SafetySupervisor()
    np.testing.assert_allclose(sup.filter(np.array([0.5, 0.3]), 0.05, 0.02, 0.0), [0.5, 0.3])
    # Out-of-box commands: negative to 0, faster wheel to θ̇_max with the ratio kept.
    np.testing.assert_allclose(sup.filter(np.array([1.6, -0.2]), 0.05, 0.02, 0.001), [0.8, 0.0])
    np.testing.assert_allclose(sup.filter(np.array([1.6, 0.8]), 0.05, 0.02, 0.002), [0.8, 0.4])
    assert sup.state == S.RUN and sup.transitions == []


def test_cap_scales_speed_limit_and_releases_with_hysteresis() -> None:
    p = SafetyParams()
    sup = SafetySupervisor(p)
    e_cap = p.cap_start * p.barrier  # 0.32 m
    sup.filter(np.array([0.7, 0.35]), e_cap - 0.01, 0.0, 0.0)
    assert sup.state == S.RUN
    e_mid = 0.5 * (e_cap + p.barrier)  # 0.36 m: limit = 0.8 (1 − 0.7·0.5) = 0.52
    out = sup.filter(np.array([0.7, 0.35]), e_mid, 0.0, 1.0)
    assert sup.state == S.CAP
    limit = p.theta_dot_max * (1 - (1 - p.cap_min_scale) * 0.5)
    np.testing.assert_allclose(out, [limit, limit * 0.5])  # ratio (curvature) kept
    assert out[0] == pytest.approx(0.52)
    # Limit decreases monotonically as E approaches O.
    lims = [
        sup.filter(np.array([0.8, 0.8]), e, 0.0, 1.0 + i * DT)[0]
        for i, e in enumerate(np.linspace(e_cap, p.barrier - 1e-6, 20))
    ]
    assert np.all(np.diff(lims) < 0) and lims[-1] == pytest.approx(
        p.theta_dot_max * p.cap_min_scale, rel=1e-4
    )
    # Hysteresis: stays in CAP just below the cap threshold, leaves below (cap − hyst)·O.
    sup.filter(np.array([0.5, 0.5]), e_cap - 0.005, 0.0, 2.0)
    assert sup.state == S.CAP
    sup.filter(np.array([0.5, 0.5]), (p.cap_start - p.cap_hysteresis) * p.barrier - 0.001, 0.0, 2.1)
    assert sup.state == S.RUN
    assert [(tr.source, tr.target) for tr in sup.transitions] == [(S.RUN, S.CAP), (S.CAP, S.RUN)]
    assert [tr.t for tr in sup.transitions] == [1.0, 2.1]


def test_barrier_crossing_brakes_deterministically_then_latches() -> None:
    p = SafetyParams()
    sup = SafetySupervisor(p)
    sup.filter(np.array([0.6, 0.3]), 0.1, 0.0, 0.0)
    first = sup.filter(np.array([0.6, 0.3]), p.barrier, 0.0, DT)
    assert sup.state == S.BRAKE
    assert "barrier" in sup.transitions[-1].reason
    outs = np.vstack([first, run_brake(sup, 2 * DT, (0.6, 0.3))])
    # Linear ramp from the last command, within the θ̈ bound, wheel ratio kept, ends at 0.
    dec = -np.diff(outs, axis=0) / DT
    assert np.all(dec <= p.theta_ddot_max + 1e-9) and np.all(dec >= -1e-12)
    np.testing.assert_allclose(outs[:-1, 1], 0.5 * outs[:-1, 0], atol=1e-12)
    duration = 0.6 / p.theta_ddot_max  # 3 s
    assert sup.state == S.SAFE_STOP
    assert sup.transitions[-1].t == pytest.approx(DT + duration, abs=2 * DT)
    # Deterministic: a second supervisor given the same inputs brakes identically.
    sup2 = SafetySupervisor(p)
    sup2.filter(np.array([0.6, 0.3]), 0.1, 0.0, 0.0)
    first2 = sup2.filter(np.array([0.6, 0.3]), p.barrier, 0.0, DT)
    np.testing.assert_array_equal(np.vstack([first2, run_brake(sup2, 2 * DT, (0.6, 0.3))]), outs)
    # Latched: good inputs keep the output at zero until reset.
    for i in range(100):
        np.testing.assert_array_equal(
            sup.filter(np.array([0.5, 0.5]), 0.0, 0.0, 10 + i * DT), [0.0, 0.0]
        )
    assert sup.latched
    sup.reset(20.0)
    assert sup.state == S.RUN and not sup.latched
    np.testing.assert_allclose(sup.filter(np.array([0.5, 0.5]), 0.0, 0.0, 20.001), [0.5, 0.5])
    reasons = [tr.reason for tr in sup.transitions]
    assert reasons[-1] == "operator reset"
    assert [tr.target for tr in sup.transitions] == [S.BRAKE, S.SAFE_STOP, S.RUN]


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"E": math.nan}, "non-finite pose error"),
        ({"E": math.inf}, "non-finite pose error"),
        ({"pose_age_s": 0.3}, "stale pose"),
        ({"pose_age_s": math.nan}, "stale pose"),
        ({"sensors_ok": False}, "sensor dropout"),
        ({"cmd": (math.nan, 0.4)}, "non-finite command"),
        ({"cmd": (0.4, math.inf)}, "non-finite command"),
    ],
)
def test_faults_trigger_braking_with_reason(kwargs: dict, reason: str) -> None:
    sup = SafetySupervisor()
    sup.filter(np.array([0.5, 0.4]), 0.05, 0.0, 0.0)
    args = {"cmd": (0.5, 0.4), "E": 0.05, "pose_age_s": 0.0, "sensors_ok": True} | kwargs
    out = sup.filter(
        np.array(args["cmd"]), args["E"], args["pose_age_s"], 0.5, sensors_ok=args["sensors_ok"]
    )
    assert np.all(np.isfinite(out))
    assert sup.state == S.BRAKE
    assert sup.transitions[-1].reason.startswith(reason)
    assert sup.transitions[-1].t == 0.5
    np.testing.assert_allclose(out, [0.5, 0.4])  # braking starts from the last safe command
    outs = run_brake(sup, 0.501, (math.nan, math.nan))
    assert np.all(np.isfinite(outs)) and sup.state == S.SAFE_STOP


def test_estop_goes_straight_to_latched_stop() -> None:
    sup = SafetySupervisor()
    sup.filter(np.array([0.7, 0.7]), 0.0, 0.0, 0.0)
    sup.estop(1.25)
    assert sup.state == S.SAFE_STOP
    assert (sup.transitions[-1].source, sup.transitions[-1].target) == (S.RUN, S.SAFE_STOP)
    assert sup.transitions[-1].reason == "e-stop" and sup.transitions[-1].t == 1.25
    np.testing.assert_array_equal(sup.filter(np.array([0.7, 0.7]), 0.0, 0.0, 1.251), [0, 0])
    sup.estop(1.3, "second press")  # already latched: no new transition
    assert len(sup.transitions) == 1
    sup.reset(2.0)
    np.testing.assert_allclose(sup.filter(np.array([0.7, 0.7]), 0.0, 0.0, 2.001), [0.7, 0.7])


def test_params_and_shape_validation() -> None:
    with pytest.raises(ControlError, match="cap_start"):
        SafetyParams(cap_start=1.2)
    with pytest.raises(ControlError, match="barrier"):
        SafetyParams(barrier=-1.0)
    with pytest.raises(ControlError, match="2 wheel speeds"):
        SafetySupervisor().filter(np.zeros(3), 0.0, 0.0, 0.0)


finite_or_not = st.one_of(
    st.floats(-5.0, 5.0), st.just(math.nan), st.just(math.inf), st.just(-math.inf)
)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not, st.booleans()),
        min_size=1,
        max_size=60,
    )
)
def test_output_is_always_finite_and_in_the_box(steps: list) -> None:
    sup = SafetySupervisor()
    for i, (r, l_, e, age, ok) in enumerate(steps):
        out = sup.filter(np.array([r, l_]), abs(e), abs(age) * 0.1, i * DT, sensors_ok=ok)
        assert np.all(np.isfinite(out))
        assert np.all(out >= 0.0) and np.all(out <= sup.params.theta_dot_max + 1e-12)
    # Every state change is logged, in time order, with a reason.
    states = [S.RUN] + [tr.target for tr in sup.transitions]
    assert all(a != b for a, b in itertools.pairwise(states))
    assert all(tr.reason for tr in sup.transitions)
    assert sup.state == states[-1]


def test_future_stamp_is_not_a_fresh_pose() -> None:
    # A pose stamped 1e9 s ahead has age −1e9: it must not pass as fresh (issue 15).
    sup = SafetySupervisor()
    sup.filter(np.array([0.5, 0.4]), 0.05, 0.0, 0.0)
    sup.filter(np.array([0.5, 0.4]), 0.05, -0.01, 0.001)  # within the clock tolerance
    assert sup.state == S.RUN
    sup.filter(np.array([0.5, 0.4]), 0.05, -1e9, 0.002)
    assert sup.state == S.BRAKE and "future" in sup.transitions[-1].reason


def test_pose_suspicion_caps_within_the_ddot_bound_and_a_fault_brakes() -> None:
    p = SafetyParams()
    sup = SafetySupervisor(p)
    sup.filter(np.array([0.7, 0.7]), 0.05, 0.0, 0.0)
    outs = [sup.filter(np.array([0.7, 0.7]), 0.05, 0.0, (i + 1) * DT, pose_suspect="gate")
            for i in range(200)]
    assert sup.state == S.CAP and sup.transitions[-1].reason == "pose suspect: gate"
    top = np.array(outs)[:, 0]
    dec = -np.diff(top) / DT
    assert np.all(dec <= p.theta_ddot_max + 1e-9) and top[-1] == pytest.approx(
        0.7 - p.theta_ddot_max * 0.199, abs=1e-9)
    # The suspicion clears: back to RUN (E is small), the envelope recovers at the same rate.
    sup.filter(np.array([0.7, 0.7]), 0.05, 0.0, 0.3)
    assert sup.state == S.RUN
    sup.filter(np.array([0.7, 0.7]), 0.05, 0.0, 0.4, pose_fault="frozen pose for 0.25 s")
    assert sup.state == S.BRAKE
    assert sup.transitions[-1].reason == "pose fault: frozen pose for 0.25 s"


def test_braking_follows_the_command_inside_the_envelope_rate_limited() -> None:
    # Steered braking: the controller may still steer (here it straightens the robot), but
    # no wheel exceeds the falling envelope or changes faster than θ̈_max.
    p = SafetyParams()
    sup = SafetySupervisor(p)
    sup.filter(np.array([0.6, 0.3]), 0.1, 0.0, 0.0)
    sup.filter(np.array([0.6, 0.3]), p.barrier, 0.0, DT)
    outs = []
    t = 2 * DT
    while sup.state != S.SAFE_STOP and t < 10.0:
        outs.append(sup.filter(np.array([0.6, 0.6]), p.barrier, 0.0, t))
        t += DT
    o = np.array(outs)
    env = np.maximum(0.6 * (1.0 - (np.arange(len(o)) + 1) * DT / (0.6 / p.theta_ddot_max)), 0)
    assert np.all(o.max(axis=1) <= env + 1e-9)
    assert np.all(np.abs(np.diff(o, axis=0)) <= p.theta_ddot_max * DT + 1e-12)
    assert o[200, 1] > 0.3  # the slower wheel did follow the command up
    assert t == pytest.approx(DT + 0.6 / p.theta_ddot_max, abs=3 * DT)


def test_measurement_margin_tightens_the_barrier_for_a_noisy_pose() -> None:
    # Issue 15: the barrier must hold on the TRUE error; with a pose off by up to m metres
    # the supervisor brakes at E >= O - m (and caps from cap_start·(O - m)).
    p = SafetyParams(measurement_margin=0.1)
    sup = SafetySupervisor(p)
    sup.filter(np.array([0.5, 0.5]), 0.29, 0.0, 0.0)
    assert sup.state == S.CAP  # 0.29 >= 0.8 · 0.3
    sup.filter(np.array([0.5, 0.5]), 0.3001, 0.0, DT)
    assert sup.state == S.BRAKE and "O - margin = 0.300" in sup.transitions[-1].reason
    assert SafetySupervisor(SafetyParams())._o == 0.4  # None on a bare supervisor: 0
    with pytest.raises(ControlError, match="measurement_margin"):
        SafetyParams(measurement_margin=0.3)


def test_scenario_derives_the_margin_from_the_pose_source() -> None:
    from control_loop.pose_source import make_pose_source
    from control_loop.scenarios import run_scenario
    from control_loop.thresholds import MARGIN_SIGMAS

    ins = make_pose_source("ins", 0)
    res = run_scenario("asphalt", "no-nmpc", pose_source=ins, laps=0.01, check_lyapunov=False)
    assert res.completed
    sigma = ins.noise_sigma[0]
    assert sigma == pytest.approx(0.05 / math.sqrt(2))
    assert res.barrier_margin == pytest.approx(MARGIN_SIGMAS * sigma)
    exact = run_scenario("asphalt", "no-nmpc", pose_source="truth", laps=0.01,
                         check_lyapunov=False)
    assert exact.barrier_margin == 0.0  # exact poses: the paper's barrier
    # exp(-k²/2) = 5 %: a 2-D Gaussian error exceeds k σ one time in twenty
    assert math.exp(-MARGIN_SIGMAS**2 / 2) == pytest.approx(0.05, abs=0.001)
