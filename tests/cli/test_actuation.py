"""``vslam actuation`` (``vslam.cli.actuation``) through the CLI entry: every flag reaches the
experiment's settings as documented (sensor and command models, conditions, RSDNN gain), the
table and JSON show the report the experiment returned, and bad values are refused in one line
before anything is simulated. The simulation is replaced by a stand-in returning a hand-made
report, so each test takes milliseconds (tests/control_loop/test_actuation.py runs it for real).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

import control_loop.actuation as actuation
from control_loop.actuation import (
    DEFAULT_CONDITIONS,
    ActuationReport,
    ActuationSettings,
    ControllerResult,
)
from control_loop.sensors import DEFAULT_WHEEL_QUANTUM, CommandModel, SensorModel
from vslam.cli.main import main

ROWS = (ControllerResult("rsdnn", 3.0, 0.025, 4.55, 0.008, 0.009),
        ControllerResult("sdnn", 3.5, 0.08, math.nan, 0.05, 0.051))


class FakeRun:
    """Stands in for run_actuation: records its settings and gains, returns ROWS per
    condition and as the mean."""

    def __init__(self) -> None:
        self.calls: list[tuple[ActuationSettings, Any]] = []

    def __call__(self, settings: ActuationSettings, progress: Any = None,
                 rsdnn_gains: Any = None, **_: Any) -> ActuationReport:
        self.calls.append((settings, rsdnn_gains))
        if progress is not None:
            progress("nominal: rsdnn")
        return ActuationReport(ROWS, {c.name: ROWS for c in settings.conditions}, settings)


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeRun:
    """run_actuation replaced where the command imports it from."""
    run = FakeRun()
    monkeypatch.setattr(actuation, "run_actuation", run)
    return run


def _settings(fake: FakeRun) -> ActuationSettings:
    (call,) = fake.calls
    return call[0]


def test_defaults_are_the_papers_experiment(fake: FakeRun) -> None:
    """No flags: 15 s runs, a 0.6 rad/s step, E = 0.2 m, seed 0, all four conditions, the
    default sensor (σ 0.005 rad/s, 0.1-rpm quantum, 3 ms delay), 1-rpm commands, k_I = 0."""
    assert main(["actuation"]) == 0
    s = _settings(fake)
    assert (s.duration, s.step_speed, s.E, s.seed) == (15.0, 0.6, 0.2, 0)
    assert s.conditions == DEFAULT_CONDITIONS
    assert s.sensor == SensorModel(0.005, DEFAULT_WHEEL_QUANTUM, 0.003)
    assert s.command == CommandModel(quantum=1.0)
    assert fake.calls[0][1].ki == 0.0


def test_flags_reach_the_settings(fake: FakeRun) -> None:
    """Every numeric flag lands in its field; the conditions are the named ones in the given
    order (spaces ignored); --rsdnn-ki sets the RSDNN gain."""
    assert main(["actuation", "--duration", "6", "--step", "0.4", "--E", "0.15", "--seed", "7",
                 "--conditions", "heavy-turn, nominal", "--noise", "0.01", "--quantum", "0",
                 "--delay", "0.004", "--rsdnn-ki", "1000"]) == 0
    s = _settings(fake)
    assert (s.duration, s.step_speed, s.E, s.seed) == (6.0, 0.4, 0.15, 7)
    assert [c.name for c in s.conditions] == ["heavy-turn", "nominal"]
    assert s.sensor == SensorModel(0.01, 0.0, 0.004)
    assert fake.calls[0][1].ki == 1000.0


def test_ideal_sensor_zeroes_what_is_not_overridden(fake: FakeRun) -> None:
    """--ideal-sensor: a perfect instantaneous sensor and unquantised commands; a flag given
    beside it (--noise 0.02) still wins for its own field."""
    assert main(["actuation", "--ideal-sensor"]) == 0
    assert _settings(fake).sensor == SensorModel(0.0, 0.0, 0.0)
    assert _settings(fake).command == CommandModel(quantum=0.0)
    fake.calls.clear()
    assert main(["actuation", "--ideal-sensor", "--noise", "0.02"]) == 0
    assert _settings(fake).sensor == SensorModel(0.02, 0.0, 0.0)


def test_table_and_json_file_show_the_report(fake: FakeRun, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """The mean table (titled with the number of conditions) and one table per condition on
    stdout; --json FILE holds the report's rows, NaN settling time as null."""
    out = tmp_path / "act.json"
    assert main(["actuation", "--conditions", "nominal,hot-oil", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table III (mean over 2 conditions)" in text
    assert text.count("rsdnn") >= 3 and "nominal" in text and "hot-oil" in text
    doc = json.loads(out.read_text())
    assert doc["controllers"] == [
        {"name": "rsdnn", "peak_time_s": 3.0, "overshoot_mps": 0.025, "settling_time_s": 4.55,
         "steady_state_error_mps": 0.008},
        {"name": "sdnn", "peak_time_s": 3.5, "overshoot_mps": 0.08, "settling_time_s": None,
         "steady_state_error_mps": 0.05}]
    assert doc["measured_steady_state_error_mps"] == {"rsdnn": 0.009, "sdnn": 0.051}
    assert list(doc["per_condition"]) == ["nominal", "hot-oil"]
    assert doc["settings"]["duration"] == 15.0


def test_json_to_stdout_moves_the_tables_to_stderr(fake: FakeRun,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """--json -: stdout is exactly one JSON document (pipeable), the tables go to stderr."""
    assert main(["actuation", "--conditions", "nominal", "--json", "-"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert [r["name"] for r in doc["controllers"]] == ["rsdnn", "sdnn"]
    assert "Table III (mean over 1 conditions)" in captured.err


@pytest.mark.parametrize(
    ("args", "start"),
    [
        (["--step", "nan"], "--step: expected a finite value > 0, got nan"),
        (["--E", "0"], "--E: expected a finite value > 0, got 0.0"),
        (["--duration", "inf"], "--duration: expected a finite value > 0, got inf"),
        (["--quantum", "-1"], "--quantum: expected a finite value >= 0, got -1.0"),
        (["--delay", "nan"], "--delay: expected a finite value >= 0, got nan"),
        (["--rsdnn-ki", "-5"], "--rsdnn-ki: expected a finite value >= 0, got -5.0"),
        (["--rsdnn-ki", "inf"], "--rsdnn-ki: expected a finite value >= 0, got inf"),
        (["--conditions", " , "], "--conditions: unknown []; expected some of"),
        (["--conditions", "nominal,lava,mud"], "--conditions: unknown ['lava', 'mud']; "
                                                "expected some of nominal, hot-oil, heavy-turn, "
                                                "hot-oil+heavy-turn or 'all'"),
        (["--duration", "3"], "ActuationSettings.duration: expected >= ramp time + 1 s, got 3.0"),
    ],
)
def test_bad_values_are_one_line_before_any_simulation(
        fake: FakeRun, capsys: pytest.CaptureFixture[str], args: list[str], start: str) -> None:
    """Non-finite or out-of-range values, unknown or empty condition lists and a run shorter
    than the 3 s ramp (0.6 / 0.2) + 1 s: exit 2, one ``vslam: error:`` line, nothing run."""
    assert main(["actuation", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"vslam: error: {start}")
    assert fake.calls == []
