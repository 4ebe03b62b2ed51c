"""Table III experiment on a shortened run: JSON shape, the ranking that comes out of the
simulator, and the CLI (output, bad input → exit 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from control_loop.actuation import (
    CONTROLLER_NAMES,
    ActuationCondition,
    ActuationSettings,
    report_to_json,
    run_actuation,
)
from control_loop.sensors import CommandModel, SensorModel
from vslam.cli.main import main
from vslam.errors import ControlError

OOD = ActuationCondition("hot-oil+heavy-turn", 0.5, 0.7)


@pytest.fixture(scope="module")
def report():  # type: ignore[no-untyped-def]
    s = ActuationSettings(duration=8.0, conditions=(OOD,))
    return run_actuation(s)


def test_json_shape(report) -> None:  # type: ignore[no-untyped-def]
    js = report_to_json(report)
    names = [r["name"] for r in js["controllers"]]
    assert names == list(CONTROLLER_NAMES)
    for row in js["controllers"]:
        assert set(row) == {
            "name",
            "peak_time_s",
            "overshoot_mps",
            "settling_time_s",
            "steady_state_error_mps",
        }
    json.dumps(js)  # serialisable (NaN → null)


def test_ranking_out_of_distribution(report) -> None:  # type: ignore[no-untyped-def]
    rows = {r.name: r for r in report.controllers}
    # the robust/adaptive terms earn their keep over the pure SDNN feedforward (paper: RSDNN
    # 0.008 vs SDNN 0.017 m/s), with no more overshoot
    assert rows["rsdnn"].steady_state_error_mps < 0.7 * rows["sdnn"].steady_state_error_mps
    assert rows["rsdnn"].overshoot_mps <= rows["sdnn"].overshoot_mps + 1e-3
    # the model-free RAC, which must learn the whole input, is the slowest (latest peak)
    others = [r.peak_time_s for n, r in rows.items() if n != "model-free-rac"]
    assert rows["model-free-rac"].peak_time_s > max(others) + 0.5
    for r in rows.values():
        assert np.isfinite(r.steady_state_error_mps) and np.isfinite(r.peak_time_s)
        assert r.peak_time_s >= 3.0 - 0.1  # the reference ramp ends at 3 s


def test_metrics_use_true_speed_and_measured_sse_shows_the_noise_floor(report) -> None:  # type: ignore[no-untyped-def]
    rows = {r.name: r for r in report.controllers}
    js = report_to_json(report)
    assert set(js["measured_steady_state_error_mps"]) == set(CONTROLLER_NAMES)
    mb = rows["model-based-rac"]  # its integral-like RBF term holds the mean error ~0
    sensor = report.settings.sensor
    # reading = truth + N(0, σ²): E|e_meas| ≈ r·σ·√(2/π) when the true error is ~0
    floor = 0.5 * sensor.noise_std * math.sqrt(2.0 / math.pi)
    assert mb.steady_state_error_mps < 0.3 * floor
    assert mb.measured_sse_mps == pytest.approx(floor, rel=0.25)
    for r in rows.values():  # noise only adds to the measured error
        assert r.measured_sse_mps >= r.steady_state_error_mps - 0.2 * floor


def test_rsdnn_error_is_sdnn_error_over_one_plus_loop_gain() -> None:
    # why RSDNN cannot reach zero steady-state error: its law is proportional in e, so at
    # equilibrium e_RSDNN = e_SDNN / (1 + K·G), K = the drive's local slope dω/d(rpm) (from
    # its static map, independent of the simulation), G = ½ε + γ·log²(O/(O−E))·χ̂ (final)
    from control_loop.actuation import simulate_run
    from control_loop.actuator import DrivePair, DriveParams
    from control_loop.rsdnn import RSDNN, barrier_log2
    from control_loop.sdnn import default_sdnn

    model, s = default_sdnn(), ActuationSettings(duration=8.0)
    dp = DriveParams().with_conditions(viscosity_factor=OOD.viscosity_factor)
    c = RSDNN(model)
    full = simulate_run(c, DrivePair(dp), s, OOD.load)
    ff = simulate_run(RSDNN(model, adaptive=False), DrivePair(dp), s, OOD.load)
    n = 1600
    e_full = (full.w_true[-n:] - full.ref[-n:, None]).mean(axis=0)
    e_ff = (ff.w_true[-n:] - ff.ref[-n:, None]).mean(axis=0)
    L2 = barrier_log2(s.E, c.gains.barrier_O, c.gains.e_clip)
    G = 0.5 * np.asarray(c.gains.epsilon) + np.asarray(c.gains.gamma) * L2 * c.chi_hat
    u0 = full.u[-n:].mean(axis=0)
    static = DrivePair(dp)
    K = (
        static.steady_state_wheel_speed(u0 + 5.0, OOD.load)
        - static.steady_state_wheel_speed(u0 - 5.0, OOD.load)
    ) / 10.0
    np.testing.assert_allclose(e_full, e_ff / (1.0 + K * G), rtol=0.1)
    assert np.all(np.abs(e_full) > 0.01)  # far from zero: the gain cannot be raised (~2.9 Hz)


def test_ideal_sensor_measures_the_truth() -> None:
    s = ActuationSettings(
        duration=5.0,
        conditions=(OOD,),
        sensor=SensorModel.ideal(),
        command=CommandModel(quantum=0.0),
    )
    (row,) = run_actuation(s, controllers=("model-based-rac",)).controllers
    # the reading is taken one 1 ms sample before the step it commands: same up to that shift
    assert row.measured_sse_mps == pytest.approx(row.steady_state_error_mps, rel=0.01)


def test_cli_writes_json_and_rejects_bad_input(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "act.json"
    rc = main(["actuation", "--duration", "5", "--conditions", "hot-oil", "--json", str(out)])
    assert rc == 0
    js = json.loads(out.read_text())
    assert [r["name"] for r in js["controllers"]] == list(CONTROLLER_NAMES)
    assert "Steady-state" in capsys.readouterr().out
    assert main(["actuation", "--conditions", "lava"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vslam: error: --conditions") and err.count("\n") == 1
    assert main(["actuation", "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert main(["actuation", "--noise", "-0.1"]) == 2
    assert capsys.readouterr().err.startswith("vslam: error: --noise")


def test_model_based_rac_integrates_to_the_static_map_at_every_level() -> None:
    # Why Table III's steady-state ranking cannot come out here: the RBF term adapted at a
    # fixed operating point is an integrator, so at the end of each hold of a multi-level
    # reference the rpm command sits where the drive's own static map (independent of the
    # simulation) gives the reference speed, with ~0 true error.
    from control_loop.actuation import simulate_run
    from control_loop.actuator import DrivePair, DriveParams
    from control_loop.baselines import ModelBasedRAC

    s = ActuationSettings(duration=16.0, sensor=SensorModel.ideal(), command=CommandModel(0))
    n = round(s.duration / s.dt)
    t = np.arange(n) * s.dt
    ref = np.where(t < 8.0, np.minimum(0.2 * t, 0.6), np.minimum(0.6 + 0.2 * (t - 8.0), 1.2))
    load = np.full(n, 0.15)
    dp = DriveParams()
    run = simulate_run(ModelBasedRAC(dp), DrivePair(dp), s, load, reference=ref)
    static = DrivePair(dp)
    for end, level in ((8.0, 0.6), (16.0, 1.2)):
        sel = (t >= end - 1.0) & (t < end)
        assert np.abs(run.w_true[sel] - level).mean() < 2e-3  # rad/s, ~0.1 % of the level
        u = run.u[sel].mean(axis=0)
        np.testing.assert_allclose(static.steady_state_wheel_speed(u, 0.15), level, atol=3e-3)
    # arrays equal to the defaults reproduce the default step exactly
    a = simulate_run(ModelBasedRAC(dp), DrivePair(dp), ActuationSettings(duration=5.0), 0.15)
    b = simulate_run(ModelBasedRAC(dp), DrivePair(dp), ActuationSettings(duration=5.0),
                     np.full(5000, 0.15), reference=a.ref)
    np.testing.assert_array_equal(a.w_true, b.w_true)
    with pytest.raises(ControlError, match="reference"):
        simulate_run(ModelBasedRAC(dp), DrivePair(dp), s, 0.15, reference=ref[:10])
