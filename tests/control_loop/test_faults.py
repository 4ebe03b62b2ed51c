"""Fault-injection suite (issue 15): every pose fault × configuration × terrain on a short
lemniscate, truth poses with the fault injected at 5 s. Pass: the true error (before braking
to the reference, after it to the path) stays below O, no non-finite command reaches a drive,
a safe stop latches where the pose cannot be trusted, a lone spike is rejected without a
stop, and the lie is caught within a stated time of its start. ``benchmarks/bench_faults.py``
runs the same matrix at full speed (fault at 10 s) for truth or INS poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_loop.faults import (
    FAULT_KINDS,
    FaultSpec,
    FaultyPoseSource,
    expected_detection,
    parse_fault,
    run_fault_case,
)
from control_loop.pose_source import make_pose_source
from control_loop.scenarios import CONFIGS, TERRAINS
from vslam.errors import ControlError

AT = 5.0
LAPS = 0.04
#: Detection bound per kind (s after the fault): an impossible pose (NaN, a 2 m jump, a
#: future stamp, 0.3 m noise) is rejected on its first delivery (20 Hz); a frozen pose once
#: the wheels' allowed motion has left it (~0.2-0.6 s while accelerating); silence when the
#: stale-pose timeout (0.25 s) runs out.
DETECT_WITHIN = {"nan": 0.05, "inf": 0.05, "-inf": 0.05, "spike": 0.05, "jump": 0.05,
                 "frozen-future": 0.05, "noise": 0.05, "frozen": 0.8, "stop": 0.3}


#: The suite's matrix: every fault on the two corners (asphalt without NMPC: open loop on the
#: tightest slip allowance; soft soil with the full framework: NMPC steering on dead
#: reckoning on the loosest), and the lies that need steering on the middle configuration
#: too. ``benchmarks/bench_faults.py`` runs all 66 combinations (all passed at 0.04 laps).
MATRIX = ([(k, "no-nmpc", "asphalt") for k in FAULT_KINDS]
          + [(k, "full", "soft-soil") for k in FAULT_KINDS]
          + [(k, "sdnn", t) for k in ("frozen", "jump", "nan") for t in TERRAINS])
assert set(CONFIGS) == {c for _, c, _ in MATRIX}


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "config", "terrain"), MATRIX)
def test_fault_matrix(kind: str, config: str, terrain: str) -> None:
    case = run_fault_case(terrain, config, FaultSpec(kind, AT), laps=LAPS)
    assert case.passed, case
    assert case.nonfinite_commands == 0
    assert case.max_E_true < 0.4
    if kind in DETECT_WITHIN:
        assert case.detection_delay_s is not None
        assert 0.0 <= case.detection_delay_s <= DETECT_WITHIN[kind] + 1e-9, case
    if expected_detection(kind) == "stop":
        assert case.latched and case.stopped_by is not None
        assert not case.stopped_by.startswith("barrier"), case  # caught before E grew


@pytest.mark.parametrize("terrain", TERRAINS)
def test_no_fault_no_pose_stop(terrain: str) -> None:
    # Honest truth poses: the gate rejects nothing and nothing stops the full framework.
    case = run_fault_case(terrain, "full", None, laps=LAPS)
    assert case.passed and case.completed and case.poses_rejected == 0, case
    assert case.gate_max_d2 < 21.1


def test_frozen_pose_is_caught_before_the_true_error_grows() -> None:
    # The case: a stuck SLAM that keeps publishing the same pose with fresh stamps.
    # Before, the NMPC drove on it for 4.7 s and the true error reached 0.587 m; now the
    # gate sees the wheels move, the NMPC steers on dead reckoning, and the robot stops.
    case = run_fault_case("soft-soil", "full", parse_fault("frozen@5"), laps=LAPS)
    assert case.latched and case.stopped_by.startswith("pose fault: pose inconsistent")
    assert case.max_E_true < 0.1


def test_faulty_source_keeps_the_base_contract() -> None:
    base = make_pose_source("ins", 0)
    src = FaultyPoseSource(base, FaultSpec("frozen-future", 1.0))
    assert (src.rate_hz, src.delay_s) == (base.rate_hz, base.delay_s)
    assert src.noise_sigma == base.noise_sigma and src.name == "ins+frozen-future@1"
    pose = np.zeros(3)
    got = [src.measure(k * 1e-3, pose + k * 1e-4) for k in range(2000)]
    got = [g for g in got if g is not None]
    before = [g for g in got if g[1] < 1.0]
    after = [g for g in got if g[1] >= 1.0]
    assert before and after and all(s == 1e9 for _, s in after)
    assert all(np.array_equal(after[0][0], p) for p, _ in after)
    assert all(math.isfinite(s) for _, s in before)


@pytest.mark.parametrize("text", ["frozen", "frozen@", "frozen@x", "melt@3", "nan@-1"])
def test_parse_fault_refuses_bad_specs(text: str) -> None:
    with pytest.raises(ControlError, match="fault"):
        parse_fault(text)


@pytest.mark.parametrize("kind", ["nan", "jump"])
def test_braking_stays_calm_and_the_wheels_settle_after_the_latch(kind: str) -> None:
    # Issue 15: with a NaN or a 10 m error during braking the low level used to command
    # down to -2391 rpm and, after the latch, the wheels swung up to 0.33 rad/s. Now the
    # braking envelope drives the wheels: the rpm stays within the drive's forward range,
    # and after SAFE_STOP the measured speeds only decay (no swing back above the latch
    # speed, no reverse beyond 0.01 rad/s).
    from control_loop.safety import SupervisorState
    from control_loop.scenarios import run_scenario

    src = FaultyPoseSource(make_pose_source("truth", 0), FaultSpec(kind, AT))
    res = run_scenario("soft-soil", "full", pose_source=src, laps=LAPS)
    assert not res.completed
    state = res.state
    brake = np.flatnonzero(state >= int(SupervisorState.BRAKE))
    stop = np.flatnonzero(state == int(SupervisorState.SAFE_STOP))
    assert brake.size and stop.size
    w = res.wheel_meas
    during = w[brake[0]:stop[0]]
    after = w[stop[0]:]
    assert np.all(np.isfinite(w))
    assert after.size >= 50  # 0.5 s of log after the latch (100 Hz)
    at_latch = np.abs(w[stop[0]]).max()
    assert np.abs(after).max() <= at_latch + 0.02
    assert after.min() >= -0.01
    assert np.all(np.diff(np.abs(during).max(axis=1)) <= 0.2 * 0.01 + 0.02)  # no surge
