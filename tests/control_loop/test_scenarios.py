"""Tests of the closed-loop scenarios: result shape, supervisor stops on faults, and (slow) the
paper's outcomes on a shortened lemniscate (a quarter lap, through the first tight turn)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from control_loop.pose_source import SampledPoseSource
from control_loop.reference import LemniscateParams
from control_loop.scenarios import CLOSED_LOOP_GAINS, JSON_KEYS, ScenarioResult, run_scenario
from control_loop.scheduler import SchedulerParams
from control_loop.terrain import IdealTerrain
from vslam.errors import ControlError

SHORT = 0.25  # laps: 14.9 m, includes the 1.9 m-radius turn at (16.9, 9.9)
# A 1.2 m stretch with brisk ramps: ~7 s of robot time, for the fast tests.
TINY = LemniscateParams(laps=0.02, max_accel=0.1)
QUICK = SchedulerParams(settle_s=0.5)


def tight_turn_mask(res: ScenarioResult) -> np.ndarray:
    """Log samples where the reference turns tightly (|θ̇_R − θ̇_L| > 0.25 rad/s)."""
    from control_loop.reference import lemniscate_path

    ref = lemniscate_path(LemniscateParams(laps=SHORT))
    w = ref.wheel_speeds(res.t)
    return np.abs(w[:, 0] - w[:, 1]) > 0.25


def test_short_ideal_run_tracks_and_reports_exact_keys() -> None:
    res = run_scenario(IdealTerrain(), "full", path_params=TINY, scheduler_params=QUICK)
    assert res.completed and res.stopped_by is None
    doc = res.to_json()
    assert tuple(doc) == JSON_KEYS
    json.dumps(doc)  # JSON-safe
    assert doc["min_margin"] == pytest.approx(0.4 - doc["max_E"])
    assert res.max_E < 0.1
    assert res.nmpc_ms_p50 is not None and res.nmpc_ms_p99 >= res.nmpc_ms_p50
    assert res.t.shape[0] == res.pose.shape[0] == res.E.shape[0] == res.state.shape[0]
    assert res.wheel_ref.shape == res.wheel_meas.shape == (res.t.shape[0], 2)
    assert np.all(res.state == 0)  # never left RUN
    assert res.lyapunov_worst_margin is not None and res.lyapunov_mu > 0


def test_no_nmpc_json_has_null_timings() -> None:
    res = run_scenario(IdealTerrain(), "no-nmpc", path_params=TINY, scheduler_params=QUICK)
    doc = res.to_json()
    assert doc["nmpc_ms_p50"] is None and doc["nmpc_ms_p99"] is None
    assert doc["completed"] is True


def test_pose_dropout_brakes_and_latches() -> None:
    src = SampledPoseSource(rate_hz=20.0, dropout_after_s=3.0, name="flaky")
    res = run_scenario("asphalt", "sdnn", pose_source=src, path_params=TINY, scheduler_params=QUICK)
    assert not res.completed
    assert res.stopped_by is not None and res.stopped_by.startswith("stale pose")
    targets = [tr[2] for tr in res.transitions]
    assert targets[:2] == ["BRAKE", "SAFE_STOP"]
    assert 3.0 < res.transitions[0][0] < 3.0 + 0.25 + 0.06  # first missing pose + timeout
    assert np.all(np.isfinite(res.wheel_ref))
    # Deterministic braking: the commanded wheel speeds never rise after the stop trigger.
    after = res.t >= res.transitions[0][0]
    assert np.all(np.diff(res.wheel_ref[after], axis=0) <= 1e-12)


def test_bad_config_raises() -> None:
    with pytest.raises(ControlError, match="config"):
        run_scenario("asphalt", "nmpc-only")
    with pytest.raises(ControlError, match="laps"):
        run_scenario("asphalt", "full", laps=math.nan)


@pytest.mark.slow
def test_paper_outcomes_on_soft_soil_short_path() -> None:
    runs = {c: run_scenario("soft-soil", c, laps=SHORT) for c in ("no-nmpc", "sdnn", "full")}
    # (1) drifts past O and the supervisor stops it.
    r1 = runs["no-nmpc"]
    assert not r1.completed and r1.stopped_by is not None and "barrier" in r1.stopped_by
    assert r1.max_E >= 0.4
    # (2) and (3) stay within O.
    r2, r3 = runs["sdnn"], runs["full"]
    assert r2.completed and r3.completed
    assert r2.max_E < 0.4 and r3.max_E < 0.4
    # (3) tracks the wheels best and has the smaller pose error: soft soil's rolling
    # resistance lies beyond the SDNN's training loads, so the pure SDNN policy undershoots.
    assert r3.wheel_rmse < r2.wheel_rmse
    assert r3.rms_E < r2.rms_E and r3.max_E < r2.max_E
    # Stability claim along (3): V̄̇ ≤ −μV̄ + ℓ on (nearly) every logged sample.
    assert r3.lyapunov_violation_fraction is not None and r3.lyapunov_violation_fraction < 0.01


@pytest.mark.slow
def test_nmpc_configs_finish_on_asphalt_short_path() -> None:
    for config in ("sdnn", "full"):
        res = run_scenario("asphalt", config, laps=SHORT)
        assert res.completed, (config, res.stopped_by)
        assert res.max_E < 0.4


def _assert_errors_peak_in_the_tight_turn(res: ScenarioResult) -> None:
    turn = tight_turn_mask(res)
    moving = (res.t > 15.0) & (res.t < res.t[-1] - 10.0)
    assert turn[int(np.argmax(np.where(moving, res.E, 0.0)))]
    assert res.E[turn & moving].mean() > res.E[~turn & moving].mean()


@pytest.mark.slow
def test_sdnn_errors_peak_at_the_tight_turn_on_asphalt() -> None:
    # (2)'s largest errors at the sharp turn: the turning load makes the pure SDNN policy
    # lag on the outer side (measured: max E at t = 48 s, inside the 1.9 m-radius turn)
    _assert_errors_peak_in_the_tight_turn(run_scenario("asphalt", "sdnn", laps=SHORT))


@pytest.mark.slow
@pytest.mark.xfail(
    reason="on soft soil (2)'s largest errors come from the high-slip, high-resistance "
    "patches of the seeded field, not from the turn (measured: max E at t = 18.8 s, straight)",
    strict=True,  # deterministic: if the peak ever moves to the turn, this must be revisited
)
def test_sdnn_errors_peak_at_the_tight_turn_on_soft_soil() -> None:
    _assert_errors_peak_in_the_tight_turn(run_scenario("soft-soil", "sdnn", laps=SHORT))


@pytest.fixture(scope="module")
def asphalt_no_nmpc() -> ScenarioResult:
    """Config (1) on asphalt, short path, default gains (shared by two slow tests)."""
    return run_scenario("asphalt", "no-nmpc", laps=SHORT)


@pytest.mark.slow
def test_no_nmpc_finishes_on_asphalt_short_path(asphalt_no_nmpc: ScenarioResult) -> None:
    res = asphalt_no_nmpc
    assert res.completed, res.stopped_by
    assert res.max_E < 0.25
    assert res.wheel_rmse < 0.01


@pytest.mark.slow
def test_paper_law_alone_leaves_large_wheel_errors_without_nmpc(
    asphalt_no_nmpc: ScenarioResult,
) -> None:
    # why CLOSED_LOOP_GAINS carries integral action: the paper's proportional law (k_I = 0)
    # tracks the asphalt wheel references far worse, which without pose feedback is drift
    paper = run_scenario(
        "asphalt", "no-nmpc", laps=SHORT, gains=dataclasses.replace(CLOSED_LOOP_GAINS, ki=0.0)
    )
    ours = asphalt_no_nmpc
    assert CLOSED_LOOP_GAINS.ki > 0
    assert paper.wheel_rmse > 5.0 * ours.wheel_rmse
    assert paper.max_E > ours.max_E
